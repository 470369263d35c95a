"""a2s ground floor: capture formats, the workspace, registration and exports.

Holds only the code version on purpose: importing a subpackage (for example the synthetic world in
``a2s_slam.synth``) must not pull in the rest of the pipeline.
"""

# The version of all three packages (pyproject.toml reads it from here). A workspace's caches are kept
# under it (registration_store.CACHE), so a new version never reuses what an older one computed: bump it
# with every change to what a cached step computes (odometry, features, verdicts, refinements, the
# localizer), not only for releases.
__version__ = "0.2.0"
