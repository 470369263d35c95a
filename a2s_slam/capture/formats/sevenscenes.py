"""7-Scenes / 3DMatch style folder: ``frame-N.color.jpg|png``, ``frame-N.depth.png`` (uint16 mm),
optional ``frame-N.pose.txt`` (4x4 camera-to-world, OpenCV axes; 7-Scenes' rotations are orthonormal
only to about 4e-4, which is worth up to a degree in a trace-based angle, so the adapter gives the nearest
rotation), ``camera-intrinsics.txt``
(the depth camera's 3x3 K) and optionally ``color-intrinsics.txt`` (the colour camera's 3x3 K),
each in the folder or its parent.

Frame numbers are those of the 30 fps source sequence, so timestamps are N / 30 s. 7-Scenes
ships only the depth camera's K and its colour is not registered to depth (see docs/formats.md):
without ``color-intrinsics.txt`` the depth camera's K is given for both images.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from a2s_slam.capture import imageio
from a2s_slam.capture.frame import CaptureSource, EncodedImage, FrameMeta
from a2s_slam.errors import CaptureError
from a2s_slam.geometry import project_to_so3

FRAME_RE = re.compile(r"^frame-(\d+)\.(color\.(?:jpg|png)|depth\.png|pose\.txt)$")
SOURCE_FPS = 30.0
INVALID_DEPTH_MM = (0, 65535)


class SevenScenesSource(CaptureSource):
    format = "7scenes"

    @staticmethod
    def detect(path: Path) -> bool:
        return path.is_dir() and any(FRAME_RE.match(p.name) for p in path.glob("frame-*"))

    def __init__(self, path: Path):
        super().__init__(path)
        files: dict[str, dict[int, Path]] = {"color": {}, "depth": {}, "pose": {}}
        for p in self.path.iterdir():
            m = FRAME_RE.match(p.name)
            if m:
                files[m.group(2).split(".")[0]][int(m.group(1))] = p
        self.color, self.depth, self.pose = files["color"], files["depth"], files["pose"]
        self.ids = sorted(self.color)
        if not self.ids:
            raise CaptureError(f"{self.path}: no frame-N.color.jpg|png files; expected a 7-Scenes/3DMatch sequence")
        if set(self.depth) != set(self.color):
            odd = sorted(set(self.depth) ^ set(self.color))[0]
            raise CaptureError(f"{self.path}: {len(self.color)} colour images but {len(self.depth)} depth images "
                               f"(frame-{odd:06d} has only one of them); every frame needs .color and .depth.png")
        self.K = self._read_intrinsics("camera-intrinsics.txt")
        if self.K is None:
            raise CaptureError(f"{self.path / 'camera-intrinsics.txt'}: missing. Write the depth camera's 3x3 K "
                               "there (for Microsoft 7-Scenes: '585 0 320' / '0 585 240' / '0 0 1')")
        K_rgb = self._read_intrinsics("color-intrinsics.txt")
        self.K_rgb = self.K if K_rgb is None else K_rgb

    def _intrinsics_file(self, name: str) -> Path | None:
        return next((f for f in (self.path / name, self.path.parent / name) if f.is_file()), None)

    def _read_intrinsics(self, name: str) -> np.ndarray | None:
        f = self._intrinsics_file(name)
        if f is None:
            return None
        try:
            K = np.loadtxt(f, dtype=np.float64).reshape(3, 3)
        except ValueError as e:
            raise CaptureError(f"{f}: expected 3 rows of 3 numbers (the 3x3 K matrix) ({e})") from None
        if not (np.all(np.isfinite(K)) and K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1])):
            raise CaptureError(f"{f}: not a camera matrix (need fx, fy > 0 and last row 0 0 1): {K.tolist()}")
        return K

    def __len__(self) -> int:
        return len(self.ids)

    def meta(self, i: int) -> FrameMeta:
        n = self.ids[i]
        return FrameMeta(source_index=n, timestamp=n / SOURCE_FPS, K_rgb=self.K_rgb.copy(), K_depth=self.K.copy(),
                         reference_pose=self._read_pose(n))

    def _read_pose(self, n: int) -> np.ndarray | None:
        f = self.pose.get(n)
        if f is None:
            return None
        try:
            T = np.loadtxt(f, dtype=np.float64).reshape(4, 4)
        except (ValueError, OSError):
            return None  # an unreadable pose only loses the reference for this frame
        if not np.all(np.isfinite(T)):
            return None
        T[:3, :3] = project_to_so3(T[:3, :3])
        return T

    def timestamps(self) -> np.ndarray:
        return np.asarray(self.ids, dtype=np.float64) / SOURCE_FPS

    def read_rgb(self, i: int) -> EncodedImage:
        f = self.color[self.ids[i]]
        return EncodedImage(imageio.read_bytes(f), f.suffix, str(f))

    def read_depth(self, i: int) -> np.ndarray:
        f = self.depth[self.ids[i]]
        return imageio.decode_png_depth(imageio.read_bytes(f), str(f), 1e-3, INVALID_DEPTH_MM)

    def files(self) -> list[Path]:
        intr = [self._intrinsics_file(n) for n in ("camera-intrinsics.txt", "color-intrinsics.txt")]
        return [f for f in intr if f is not None] + [d[n] for n in self.ids
                                                       for d in (self.color, self.depth, self.pose) if n in d]

