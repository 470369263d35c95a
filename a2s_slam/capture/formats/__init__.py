"""Capture format adapters, one small module each, and auto-detection."""

from __future__ import annotations

from pathlib import Path

from a2s_slam.capture.formats.generic import GenericSource
from a2s_slam.capture.formats.record3d import Record3DSource
from a2s_slam.capture.formats.sevenscenes import SevenScenesSource
from a2s_slam.capture.formats.tum import TUMSource
from a2s_slam.capture.frame import CaptureSource
from a2s_slam.errors import CaptureError

# Detection order matters only for folders that look like two formats at once.
FORMATS: dict[str, type[CaptureSource]] = {
    "record3d": Record3DSource,
    "7scenes": SevenScenesSource,
    "tum": TUMSource,
    "generic": GenericSource,
}

EXPECTED = """\
  record3d  a Record3D export folder (metadata + rgbd/0.jpg, 0.depth, 0.conf) or a .r3d file
  7scenes   frame-000000.color.jpg|png + frame-000000.depth.png (+ .pose.txt) and camera-intrinsics.txt
  tum       rgb.txt + depth.txt (+ groundtruth.txt) with rgb/ and depth/ images
  generic   rgb/ + depth/ (png in mm, or npy in metres) + intrinsics.yaml"""


def open_capture(path, format: str | None = None) -> CaptureSource:
    """Open a capture, detecting its format unless one is named; errors say what was expected."""
    path = Path(path)
    if not path.exists():
        raise CaptureError(f"{path}: no such file or folder")
    if format is not None:
        if format not in FORMATS:
            raise CaptureError(f"unknown format '{format}'; choose one of: {', '.join(FORMATS)}")
        return FORMATS[format](path)
    for cls in FORMATS.values():
        if cls.detect(path):
            return cls(path)
    raise CaptureError(f"{path}: not a capture layout a2s knows. Expected one of:\n{EXPECTED}\n"
                       "or name the format with --format.")
