"""a2s ground floor: capture formats, the workspace, registration and exports.

Kept empty on purpose: importing a subpackage (for example the synthetic world in
``a2s_slam.synth``) must not pull in the rest of the pipeline.
"""
