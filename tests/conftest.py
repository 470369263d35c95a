"""Shared fixtures: slices of the real captures in ../shared/data, and small generated folders."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
RECORD3D = DATA / "record3d-dance"
SEVENSCENES = DATA / "7scenes-redkitchen"


def need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"real data not found at {path} (the shared data folder sits beside the repository)")
    return path


def link_slice(src_files: list[Path], dst: Path) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    for f in src_files:
        os.symlink(f, dst / f.name)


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


def write_png16(path: Path, depth_units: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(depth_units.astype(np.uint16)).save(path)


def write_rgb(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(rgb).save(path)


def ramp_rgb(i: int, h: int = 24, w: int = 32) -> np.ndarray:
    y, x = np.mgrid[:h, :w]
    return np.stack([(x * 8 + i) % 256, (y * 8) % 256, np.full_like(x, 10 * i % 256)], -1).astype(np.uint8)


@pytest.fixture
def generic_folder(tmp_path) -> Path:
    """A generic capture: 12 frames at 30 fps, depth as png millimetres (frame i at 1 m + i cm)."""
    out = tmp_path / "generic"
    for i in range(12):
        write_rgb(out / "rgb" / f"{i:04d}.png", ramp_rgb(i))
        write_png16(out / "depth" / f"{i:04d}.png", np.full((24, 32), 1000 + 10 * i))
    (out / "intrinsics.yaml").write_text("fx: 30\nfy: 31\ncx: 15.5\ncy: 11.5\nfps: 30\n")
    return out


def write_json(path: Path, obj) -> None:
    path.write_text(json.dumps(obj))
