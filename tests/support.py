"""Helpers shared by the tests: where the real data is, and small generated images and folders."""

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


def write_png16(path: Path, depth_units: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(depth_units.astype(np.uint16)).save(path)


def write_rgb(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(rgb).save(path)


def ramp_rgb(i: int, h: int = 24, w: int = 32) -> np.ndarray:
    y, x = np.mgrid[:h, :w]
    return np.stack([(x * 8 + i) % 256, (y * 8) % 256, np.full_like(x, 10 * i % 256)], -1).astype(np.uint8)


def write_json(path: Path, obj) -> None:
    path.write_text(json.dumps(obj))


def odometry_chain(graph, T_start: np.ndarray, steps: list[np.ndarray], information: np.ndarray) -> None:
    """Poses 0..len(steps) of a pose graph at the composed odometry, and the odometry edges between them."""
    from a2s_slam.graph import Edge

    T = T_start
    for k in range(len(steps) + 1):
        graph.add_pose(k, T)
        if k < len(steps):
            T = T @ steps[k]
    for k, step in enumerate(steps):
        graph.add_edge(Edge(k, k + 1, step, information, kind="odometry", robust=False))


def assert_same_localizer(a, b) -> None:
    """Two localizers hold the same trained state (weights, frame, size, calibration): a round trip
    that lost any of it fails here even where no test frame gets a pose."""
    import torch

    sa, sb = a.head.state_dict(), b.head.state_dict()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    assert a.config == b.config and a.size == b.size and a.channels == b.channels
    np.testing.assert_array_equal(a.centre, b.centre)
    assert (a.scale, a.inflation, a.inflation_depth) == (b.scale, b.inflation, b.inflation_depth)
