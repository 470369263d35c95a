"""a2s top floor: ego-centric hierarchical diffusion of agent behaviour and the simulator."""
