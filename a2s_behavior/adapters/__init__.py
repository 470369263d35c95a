"""Dataset adapters: convert recorded datasets to ``Motion`` tracks (a2s_behavior.data).

- ``eth_ucy``: ETH/UCY pedestrian trajectories (tracks with the other pedestrians as observers, the
  leave-one-scene-out splits and the standard 8 + 12 evaluation windows).
- ``dog_mocap``: dog motion capture as 27 joint positions (z up, floor at 0, heading from the body).
- ``synthetic``: the synthetic world's ground truth.

Import the module you need (``from a2s_behavior.adapters import eth_ucy``); nothing is imported here,
so that reading one dataset does not load the others' dependencies.
"""
