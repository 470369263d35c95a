"""Generic RGB-D folder: ``rgb/`` (jpg/png), ``depth/`` (16-bit png, millimetres by default, or
npy float metres) paired by file stem, and ``intrinsics.yaml``::

    fx: 525.0          # RGB intrinsics, pixels
    fy: 525.0
    cx: 319.5
    cy: 239.5
    fps: 30            # used when there is no timestamps.txt
    depth_scale: 0.001 # metres per unit of a depth png (optional, default millimetres)
    depth: {fx: ..., fy: ..., cx: ..., cy: ...}  # optional: depth camera intrinsics if they differ

Optional ``timestamps.txt``: one time in seconds per frame, in file order.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from a2s_slam.capture import imageio
from a2s_slam.capture.frame import CaptureSource, EncodedImage, FrameMeta
from a2s_slam.errors import BadFrameError, CaptureError

RGB_EXT = (".jpg", ".jpeg", ".png")
DEPTH_EXT = (".png", ".npy")


def _K(d: dict, f: Path) -> np.ndarray:
    try:
        return np.array([[float(d["fx"]), 0, float(d["cx"])], [0, float(d["fy"]), float(d["cy"])], [0, 0, 1]])
    except (KeyError, TypeError, ValueError) as e:
        raise CaptureError(f"{f}: needs numbers fx, fy, cx, cy (problem: {e!r})") from None


def read_intrinsics_yaml(f: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """(K_rgb, K_depth, the whole mapping) from an intrinsics.yaml."""
    try:
        d = yaml.safe_load(f.read_text()) or {}
    except yaml.YAMLError as e:
        raise CaptureError(f"{f}: not valid YAML ({e})") from None
    if not isinstance(d, dict):
        raise CaptureError(f"{f}: expected a mapping with fx, fy, cx, cy")
    K = _K(d, f)
    return K, (_K(d["depth"], f) if isinstance(d.get("depth"), dict) else K.copy()), d


def _stems(folder: Path, exts) -> dict[str, Path]:
    return {p.stem: p for p in sorted(folder.iterdir()) if p.suffix.lower() in exts} if folder.is_dir() else {}


class GenericSource(CaptureSource):
    format = "generic"

    @staticmethod
    def detect(path: Path) -> bool:
        return path.is_dir() and (path / "rgb").is_dir() and (path / "depth").is_dir()

    def __init__(self, path: Path):
        super().__init__(path)
        rgb, depth = _stems(self.path / "rgb", RGB_EXT), _stems(self.path / "depth", DEPTH_EXT)
        if not rgb:
            raise CaptureError(f"{self.path / 'rgb'}: no .jpg/.png images")
        if set(rgb) != set(depth):
            odd = sorted(set(rgb) ^ set(depth))[0]
            raise CaptureError(f"{self.path}: {len(rgb)} images in rgb/ but {len(depth)} in depth/ ('{odd}' has "
                               "only one); every rgb/NAME.png|jpg needs a depth/NAME.png|npy")
        self.stems = sorted(rgb)
        self.rgb_files = [rgb[s] for s in self.stems]
        self.depth_files = [depth[s] for s in self.stems]
        f = self.path / "intrinsics.yaml"
        if not f.is_file():
            raise CaptureError(f"{f}: missing; write fx, fy, cx, cy (pixels) and fps there (see docs/formats.md)")
        self.K_rgb, self.K_depth, d = read_intrinsics_yaml(f)
        self.depth_scale = float(d.get("depth_scale", 1e-3))
        self.t = self._read_timestamps(d, f)

    def _read_timestamps(self, d: dict, intrinsics_file: Path) -> np.ndarray:
        f = self.path / "timestamps.txt"
        if f.is_file():
            try:
                t = np.loadtxt(f, dtype=np.float64, ndmin=1)
            except ValueError as e:
                raise CaptureError(f"{f}: expected one number (seconds) per line ({e})") from None
            if len(t) != len(self.stems):
                raise CaptureError(f"{f}: {len(t)} timestamps for {len(self.stems)} frames; expected one per frame")
            return t
        if "fps" not in d:
            raise CaptureError(f"{intrinsics_file}: no 'fps' and no timestamps.txt; say the frame rate with 'fps: 30'")
        return np.arange(len(self.stems)) / float(d["fps"])

    def __len__(self) -> int:
        return len(self.stems)

    def meta(self, i: int) -> FrameMeta:
        return FrameMeta(source_index=i, timestamp=float(self.t[i]), K_rgb=self.K_rgb.copy(),
                         K_depth=self.K_depth.copy())

    def timestamps(self) -> np.ndarray:
        return self.t.copy()

    def read_rgb(self, i: int) -> EncodedImage:
        f = self.rgb_files[i]
        return EncodedImage(imageio.read_bytes(f), f.suffix.lower().replace(".jpeg", ".jpg"), str(f))

    def read_depth(self, i: int) -> np.ndarray:
        f = self.depth_files[i]
        if f.suffix.lower() == ".png":
            return imageio.decode_png_depth(imageio.read_bytes(f), str(f), self.depth_scale)
        try:
            depth = np.load(f, allow_pickle=False)
        except (OSError, ValueError, EOFError) as e:
            raise BadFrameError(str(f), f"unreadable .npy depth ({e})") from None
        if depth.ndim != 2:
            raise BadFrameError(str(f), f"depth array has shape {depth.shape}, expected (rows, cols)")
        return imageio.clean_depth(depth)

    def files(self) -> list[Path]:
        extra = [self.path / n for n in ("intrinsics.yaml", "timestamps.txt") if (self.path / n).is_file()]
        return extra + self.rgb_files + self.depth_files
