"""The behaviour recording is a valid rerun file with the scene, the agent and the sampled paths."""

from __future__ import annotations

import subprocess

import numpy as np

from a2s_behavior.adapters.synthetic import simulate_world
from a2s_behavior.viz import record_behaviour
from a2s_slam.viz import view_command


def test_behaviour_recording_verifies_and_holds_the_samples(tmp_path):
    m = simulate_world(2, 30, seed=4, days=1)[0]
    samples = {11: {  # an odd frame: the recording steps by 2 and adds each sampled one
        "goal": np.ones((3, 3)), "path": np.ones((3, 5, 3)) * np.arange(5)[:, None]}}
    rrd = record_behaviour(m, samples, tmp_path / "b.rrd")
    exe = view_command(rrd, web=False)[0]
    assert subprocess.run([exe, "rrd", "verify", str(rrd)], capture_output=True, check=False).returncode == 0
    printed = subprocess.run([exe, "rrd", "print", str(rrd)], capture_output=True, text=True, check=True).stdout
    for entity in ("scene/occupancy", "scene/agent/track", "scene/agent/bones", "scene/observer",
                   "scene/samples/paths", "scene/samples/goals"):
        assert entity in printed
