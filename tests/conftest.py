"""Shared fixtures: slices of the real captures in ../shared/data, and small generated folders."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from support import RECORD3D, SEVENSCENES, link_slice, need, ramp_rgb, write_png16, write_rgb


@pytest.fixture
def record3d_slice(tmp_path) -> Path:
    """The first 30 frames (1 s at 30 fps) of the real Record3D capture, as symlinks."""
    src = need(RECORD3D)
    out = tmp_path / "dance"
    out.mkdir()
    os.symlink(src / "metadata", out / "metadata")
    link_slice([src / "rgbd" / f"{n}{k}" for n in range(30) for k in (".jpg", ".depth", ".conf")], out / "rgbd")
    return out


@pytest.fixture
def sevenscenes_slice(tmp_path) -> Path:
    """Frames 0-58 (30 frames, every 2nd) of the real 7-Scenes RedKitchen sequence, as symlinks."""
    src = need(SEVENSCENES)
    out = tmp_path / "kitchen"
    files = [src / "camera-intrinsics.txt"] + [src / f"frame-{n:06d}.{k}" for n in range(0, 60, 2)
                                                for k in ("color.jpg", "depth.png", "pose.txt")]
    link_slice(files, out)
    return out


@pytest.fixture
def generic_folder(tmp_path) -> Path:
    """A generic capture: 12 frames at 30 fps, depth as png millimetres (frame i at 1 m + i cm)."""
    out = tmp_path / "generic"
    for i in range(12):
        write_rgb(out / "rgb" / f"{i:04d}.png", ramp_rgb(i))
        write_png16(out / "depth" / f"{i:04d}.png", np.full((24, 32), 1000 + 10 * i))
    (out / "intrinsics.yaml").write_text("fx: 30\nfy: 31\ncx: 15.5\ncy: 11.5\nfps: 30\n")
    return out
