"""TUM RGB-D folder: ``rgb.txt`` and ``depth.txt`` (``timestamp filename`` lines), depth PNGs in
units of 1/5000 m, optional ``groundtruth.txt`` (``timestamp tx ty tz qx qy qz qw``, camera-to-world,
OpenCV camera axes). Each RGB image is paired with the nearest depth image in time (within
``max_dt``), and with the nearest ground-truth pose within ``max_dt``.

Intrinsics: ``intrinsics.yaml`` in the folder (fx, fy, cx, cy) if present, else the published
calibration of the Freiburg camera named in the folder (``..._freiburg1_...``).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from a2s_slam.capture import imageio
from a2s_slam.capture.formats.generic import read_intrinsics_yaml
from a2s_slam.capture.frame import CaptureSource, EncodedImage, FrameMeta
from a2s_slam.errors import CaptureError
from a2s_slam.geometry import pose_from_quat_trans

DEPTH_UNITS_PER_METRE = 5000.0
# fx, fy, cx, cy of the TUM RGB-D cameras (vision.in.tum.de/data/datasets/rgbd-dataset/file_formats).
FREIBURG_INTRINSICS = {
    "freiburg1": (517.3, 516.5, 318.6, 255.3),
    "freiburg2": (520.9, 521.0, 325.1, 249.7),
    "freiburg3": (535.4, 539.2, 320.1, 247.6),
}


def read_list(f: Path, columns: int) -> list[list[str]]:
    """Non-comment lines of a TUM list file, each split into ``columns`` fields."""
    rows = []
    for k, line in enumerate(f.read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        fields = line.split()
        if len(fields) < columns:
            raise CaptureError(f"{f}:{k}: expected {columns} fields, got {line!r}")
        rows.append(fields[:columns])
    return rows


def nearest(t_query: np.ndarray, t_ref: np.ndarray, max_dt: float) -> np.ndarray:
    """Index into sorted ``t_ref`` of the nearest time to each query, -1 where none is within max_dt."""
    t_query, t_ref = np.asarray(t_query, float), np.asarray(t_ref, float)
    if not len(t_ref):
        return np.full(len(t_query), -1)
    right = np.clip(np.searchsorted(t_ref, t_query), 0, len(t_ref) - 1)
    left = np.maximum(right - 1, 0)
    j = np.where(np.abs(t_query - t_ref[left]) <= np.abs(t_query - t_ref[right]), left, right)
    return np.where(np.abs(t_query - t_ref[j]) <= max_dt, j, -1)


class TUMSource(CaptureSource):
    format = "tum"

    @staticmethod
    def detect(path: Path) -> bool:
        return path.is_dir() and (path / "rgb.txt").is_file() and (path / "depth.txt").is_file()

    def __init__(self, path: Path, max_dt: float = 0.02):
        super().__init__(path)
        rgb = read_list(self.path / "rgb.txt", 2)
        depth = read_list(self.path / "depth.txt", 2)
        if not rgb or not depth:
            empty = "rgb.txt" if not rgb else "depth.txt"
            raise CaptureError(f"{self.path / empty}: lists no images")
        t_rgb = np.array([float(r[0]) for r in rgb])
        t_depth = np.array([float(r[0]) for r in depth])
        order = np.argsort(t_depth)
        j = nearest(t_rgb, t_depth[order], max_dt)
        keep = np.flatnonzero(j >= 0)
        if len(keep) == 0:
            raise CaptureError(f"{self.path}: no RGB image has a depth image within {max_dt} s "
                               "(rgb.txt and depth.txt timestamps do not overlap)")
        self.t = t_rgb[keep]
        self.rgb_files = [self.path / rgb[k][1] for k in keep]
        self.depth_files = [self.path / depth[order[j[k]]][1] for k in keep]
        self.source_ids = keep  # line index in rgb.txt
        self.gt = self._read_groundtruth(max_dt)
        self.K = self._read_intrinsics()

    def _read_groundtruth(self, max_dt: float) -> list[np.ndarray | None]:
        f = self.path / "groundtruth.txt"
        if not f.is_file():
            return [None] * len(self.t)
        rows = np.array(read_list(f, 8), dtype=np.float64)
        rows = rows[np.argsort(rows[:, 0])]
        j = nearest(self.t, rows[:, 0], max_dt)
        return [None if k < 0 else pose_from_quat_trans(rows[k, 4:8], rows[k, 1:4]) for k in j]

    def _read_intrinsics(self) -> np.ndarray:
        if (self.path / "intrinsics.yaml").is_file():
            return read_intrinsics_yaml(self.path / "intrinsics.yaml")[0]
        m = re.search(r"freiburg[123]", self.path.resolve().name)
        if m is None:
            raise CaptureError(f"{self.path / 'intrinsics.yaml'}: missing, and the folder name names no Freiburg "
                               "camera; write fx, fy, cx, cy there (see docs/formats.md)")
        fx, fy, cx, cy = FREIBURG_INTRINSICS[m.group(0)]
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])

    def __len__(self) -> int:
        return len(self.t)

    def meta(self, i: int) -> FrameMeta:
        return FrameMeta(source_index=int(self.source_ids[i]), timestamp=float(self.t[i]), K_rgb=self.K.copy(),
                         K_depth=self.K.copy(), reference_pose=self.gt[i])

    def timestamps(self) -> np.ndarray:
        return self.t.copy()

    def read_rgb(self, i: int) -> EncodedImage:
        f = self.rgb_files[i]
        return EncodedImage(imageio.read_bytes(f), f.suffix, str(f))

    def read_depth(self, i: int) -> np.ndarray:
        f = self.depth_files[i]
        return imageio.decode_png_depth(imageio.read_bytes(f), str(f), 1.0 / DEPTH_UNITS_PER_METRE)

    def files(self) -> list[Path]:
        lists = [self.path / n for n in ("rgb.txt", "depth.txt", "groundtruth.txt", "intrinsics.yaml")]
        return [f for f in lists if f.is_file()] + sorted(set(self.rgb_files + self.depth_files))
