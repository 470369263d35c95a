"""The synthetic world: a home, an agent living in it and a phone filming it, with full ground truth.

It writes captures in the Record3D export layout plus a ground-truth file per video, and imports
nothing from the pipeline (``a2s_slam`` outside this subpackage, ``a2s_field``, ``a2s_behavior``).
Entry points: ``a2s_slam.synth.generate.generate`` and the ``a2s-synth`` command (``cli.main``).
"""
