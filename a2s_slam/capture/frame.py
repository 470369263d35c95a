"""The capture model: a video is a sequence of frames; a source is one capture on disk.

Conventions (docs/architecture.md): metres, seconds; depth float32 with 0 = invalid;
poses ``T_world_cam`` 4x4 float64 camera-to-world with OpenCV camera axes. Adapters
convert into these conventions; nothing downstream converts again.
"""

from __future__ import annotations

import hashlib
import os
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from a2s_slam.capture import imageio


@dataclass
class FrameMeta:
    """Everything about a frame except its pixels (cheap: read without decoding images)."""

    source_index: int  # index of the frame in the source capture
    timestamp: float  # source timestamp, seconds
    K_rgb: np.ndarray  # 3x3 intrinsics of the RGB image
    K_depth: np.ndarray  # 3x3 intrinsics of the depth image (its own resolution)
    device_pose: np.ndarray | None = None  # T_world_cam from the phone (odometry), OpenCV axes
    reference_pose: np.ndarray | None = None  # ground truth; never used by the pipeline unless asked


@dataclass
class Frame:
    """One RGB-D frame in a2s conventions."""

    meta: FrameMeta
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (h, w) float32 metres, 0 = invalid
    confidence: np.ndarray | None = None  # (h, w) uint8, larger = more confident

    def __getattr__(self, name):
        # frame.timestamp, frame.K_rgb, frame.device_pose, ... read through to the metadata.
        if name.startswith("__") or name == "meta":
            raise AttributeError(name)
        return getattr(self.meta, name)


@dataclass
class EncodedImage:
    """An RGB image still in its file encoding, so ingest can store it without re-encoding."""

    data: bytes
    ext: str  # ".jpg" or ".png"
    name: str  # where it came from, for error messages

    def decode(self) -> np.ndarray:
        return imageio.decode_rgb(self.data, self.name)


class CaptureSource(ABC):
    """One capture on disk, opened and validated by a format adapter.

    Opening checks the layout as a whole (and raises CaptureError naming the file);
    reading a frame may raise BadFrameError for that frame alone.
    """

    format: str = ""

    def __init__(self, path: Path):
        self.path = Path(path)

    @abstractmethod
    def __len__(self) -> int: ...

    @abstractmethod
    def meta(self, i: int) -> FrameMeta: ...

    @abstractmethod
    def read_rgb(self, i: int) -> EncodedImage: ...

    @abstractmethod
    def read_depth(self, i: int) -> np.ndarray: ...

    def read_confidence(self, i: int) -> np.ndarray | None:
        return None

    @abstractmethod
    def files(self) -> list[Path]:
        """Every file the adapter reads, for the source checksum."""

    @property
    def fps(self) -> float:
        """Nominal frame rate from the timestamps (median spacing)."""
        t = self.timestamps()
        if len(t) < 2:
            return 0.0
        return float(1.0 / np.median(np.diff(t)))

    def timestamps(self) -> np.ndarray:
        return np.array([self.meta(i).timestamp for i in range(len(self))])

    def read(self, i: int) -> Frame:
        """Decode frame ``i`` (raises BadFrameError when one of its files is unreadable)."""
        return Frame(self.meta(i), self.read_rgb(i).decode(), self.read_depth(i), self.read_confidence(i))

    def checksum(self) -> str:
        """sha256 over the relative names and bytes of every file the adapter reads."""
        h = hashlib.sha256()
        for f in sorted(self.files()):
            h.update(os.path.relpath(f, self.path).encode())
            with open(f, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
        return h.hexdigest()
