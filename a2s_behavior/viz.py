"""Rerun recording of sampled behaviours beside the scene: the scene grid's occupied cells, the
agent's true track and bones, the observer, and at each sampled frame the K goals and paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from a2s_behavior.data import Motion
from a2s_slam.viz import PALETTE, _save


def record_behaviour(m: Motion, samples: dict[int, dict], out: Path, every: int = 2) -> Path:
    """``samples[t]`` = {"goal" (K, 3), "path" (K, F, 3)} in the world frame, sampled at frame t."""
    rec = rr.RecordingStream("a2s", recording_id=f"behaviour-{m.name}")
    rec.log("scene", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    if m.scene is not None:
        ijk = np.argwhere(m.scene.occupancy > 0.5)
        ijk = ijk[ijk[:, 2] < round(1.0 / m.scene.voxel)]  # the lowest metre: furniture, not walls' tops
        centres = m.scene.origin + (ijk + 0.5) * m.scene.voxel
        rec.log("scene/occupancy", rr.Boxes3D(centers=centres, half_sizes=np.full(3, m.scene.voxel / 2),
                                              colors=[150, 150, 150, 60]), static=True)
    rec.log("scene/agent/track", rr.LineStrips3D([m.root_xyz], colors=[[255, 255, 255]]), static=True)
    for t in sorted(set(range(0, len(m), every)) | {s for s in samples if 0 <= s < len(m)}):
        rec.set_time("time", duration=float(m.timestamps[t]))
        rec.log("scene/agent/root", rr.Points3D(m.root_xyz[t:t + 1], radii=0.06, colors=[[255, 255, 255]]))
        if m.bones is not None:
            rec.log("scene/agent/bones", rr.Points3D(m.bones[t, :, :3, 3], radii=0.02, colors=[[255, 200, 120]]))
        elif m.joints is not None:
            rec.log("scene/agent/bones", rr.Points3D(m.joints[t], radii=0.02, colors=[[255, 200, 120]]))
        if m.observers is not None and np.isfinite(m.observers[t, 0]).all():
            rec.log("scene/observer", rr.Points3D(m.observers[t, :1], radii=0.08, colors=[[0, 130, 200]]))
        if t in samples:
            s = samples[t]
            colors = PALETTE[np.arange(len(s["path"])) % len(PALETTE)]
            rec.log("scene/samples/paths", rr.LineStrips3D(list(s["path"]), colors=colors, radii=0.01))
            rec.log("scene/samples/goals", rr.Points3D(s["goal"], colors=colors, radii=0.05))
    return _save(rec, Path(out))
