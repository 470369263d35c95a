"""Record3D export folder (``metadata`` + ``rgbd/N.jpg|.depth|.conf``) and the ``.r3d`` zip of it.

``metadata`` is JSON: ``K`` column-major 3x3 for the RGB image of size ``w`` x ``h``, ``fps``,
``poses`` as ``[qx, qy, qz, qw, tx, ty, tz]`` ARKit camera-to-world (camera axes x right,
y up, z backward), optional ``dw``/``dh`` depth size. Depth is lzfse float32 metres at its
own (lower) resolution; its intrinsics are the RGB's scaled to that resolution.
"""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import liblzfse
import numpy as np

from a2s_slam.capture import imageio
from a2s_slam.capture.frame import CaptureSource, EncodedImage, FrameMeta
from a2s_slam.errors import BadFrameError, CaptureError
from a2s_slam.geometry import CV_FROM_GL, pose_from_quat_trans, scale_intrinsics


class _Folder:
    """Reads members of an export folder."""

    def __init__(self, path: Path):
        self.path = path

    def names(self) -> list[str]:
        rgbd = self.path / "rgbd"
        return [f"rgbd/{p.name}" for p in rgbd.iterdir()] if rgbd.is_dir() else []

    def read(self, name: str) -> bytes:
        return (self.path / name).read_bytes()

    def label(self, name: str) -> str:
        return str(self.path / name)


class _Zip(_Folder):
    """Reads members of a ``.r3d`` zip (the same layout, possibly under one top folder)."""

    def __init__(self, path: Path):
        super().__init__(path)
        try:
            self.zip = zipfile.ZipFile(path)
        except zipfile.BadZipFile as e:
            raise CaptureError(f"{path}: not a readable .r3d (zip) file ({e})") from None
        members = self.zip.namelist()
        meta = [m for m in members if m.rsplit("/", 1)[-1] == "metadata"]
        self.prefix = meta[0][: -len("metadata")] if meta else ""
        self.members = {m[len(self.prefix):] for m in members if m.startswith(self.prefix)}

    def names(self) -> list[str]:
        return [m for m in self.members if m.startswith("rgbd/")]

    def read(self, name: str) -> bytes:
        try:
            return self.zip.read(self.prefix + name)
        except KeyError:
            raise FileNotFoundError(self.label(name)) from None

    def label(self, name: str) -> str:
        return f"{self.path}!{self.prefix}{name}"


class Record3DSource(CaptureSource):
    format = "record3d"

    @staticmethod
    def detect(path: Path) -> bool:
        return (path.is_dir() and (path / "metadata").is_file() and (path / "rgbd").is_dir()) or (
            path.is_file() and path.suffix.lower() == ".r3d")

    def __init__(self, path: Path):
        super().__init__(path)
        self.store = _Zip(self.path) if self.path.is_file() else _Folder(self.path)
        self._read_metadata()
        self._index_frames()
        self._infer_depth_size()
        # The depth map spans the colour image's field at a lower resolution (their corners coincide;
        # scaling the principal point as plain c s would be 0.37 depth pixels off at 720 -> 192)
        self.K_depth = scale_intrinsics(self.K_rgb, self.rgb_size, self.depth_size)

    def _read_metadata(self):
        label = self.store.label("metadata")
        try:
            m = json.loads(self.store.read("metadata"))
        except (OSError, KeyError, FileNotFoundError):
            raise CaptureError(f"{label}: missing; a Record3D export has a 'metadata' JSON file "
                               "beside 'rgbd/'") from None
        except json.JSONDecodeError as e:
            raise CaptureError(f"{label}: not valid JSON ({e})") from None
        missing = [k for k in ("K", "w", "h", "fps", "poses") if k not in m]
        if missing:
            raise CaptureError(f"{label}: missing keys {missing}; expected K (3x3 column-major), w, h, fps, poses")
        self.rgb_size = (int(m["w"]), int(m["h"]))
        self.K_rgb = np.asarray(m["K"], dtype=np.float64).reshape(3, 3).T  # column-major
        self.source_fps = float(m["fps"])
        self.poses = m["poses"]
        self.depth_size = (int(m["dw"]), int(m["dh"])) if "dw" in m and "dh" in m else None

    def _index_frames(self):
        names = self.store.names()
        by_kind = {kind: sorted(int(n[5:-len(kind)]) for n in names if n.endswith(kind) and n[5:-len(kind)].isdigit())
                   for kind in (".jpg", ".depth", ".conf")}
        self.ids = by_kind[".jpg"]
        if not self.ids:
            raise CaptureError(f"{self.store.label('rgbd')}: no frames (expected rgbd/0.jpg, rgbd/0.depth, ...)")
        for kind in (".depth",) + ((".conf",) if by_kind[".conf"] else ()):
            if by_kind[kind] != self.ids:
                odd = sorted(set(self.ids) ^ set(by_kind[kind]))[0]
                raise CaptureError(
                    f"{self.store.label('rgbd')}: {len(self.ids)} .jpg files but {len(by_kind[kind])} {kind} files "
                    f"(frame {odd} has one and not the other); every frame needs N.jpg and N.depth")
        self.has_conf = bool(by_kind[".conf"])
        if len(self.poses) < self.ids[-1] + 1:
            raise CaptureError(f"{self.store.label('metadata')}: {len(self.poses)} poses for frames up to "
                               f"{self.ids[-1]}; expected one pose per frame")

    def _infer_depth_size(self):
        """Depth (cols, rows) from dw/dh, else from the RGB aspect ratio and a readable frame's pixel count."""
        if self.depth_size is not None:
            return
        w, h = self.rgb_size
        for n in self.ids:
            try:
                pixels = len(liblzfse.decompress(self.store.read(f"rgbd/{n}.depth"))) // 4
            except Exception:  # a bad frame: ingest reports it later; try the next one
                continue
            cols = round(math.sqrt(pixels * w / h))
            if cols and pixels % cols == 0:
                self.depth_size = (cols, pixels // cols)
                return
            break
        raise CaptureError(f"{self.store.label('metadata')}: cannot infer the depth size from rgbd/*.depth "
                           f"(RGB {w}x{h}); add 'dw' and 'dh' (depth width and height) to the metadata")

    def __len__(self) -> int:
        return len(self.ids)

    def meta(self, i: int) -> FrameMeta:
        n = self.ids[i]
        q = self.poses[n]
        T_world_cam_gl = pose_from_quat_trans(q[:4], q[4:7])
        return FrameMeta(source_index=n, timestamp=n / self.source_fps, K_rgb=self.K_rgb.copy(),
                         K_depth=self.K_depth.copy(),
                         device_pose=T_world_cam_gl @ CV_FROM_GL)

    def timestamps(self) -> np.ndarray:
        return np.asarray(self.ids, dtype=np.float64) / self.source_fps

    def _read(self, name: str) -> bytes:
        try:
            return self.store.read(name)
        except OSError as e:
            raise BadFrameError(self.store.label(name), f"cannot be read ({e})") from None

    def read_rgb(self, i: int) -> EncodedImage:
        name = f"rgbd/{self.ids[i]}.jpg"
        return EncodedImage(self._read(name), ".jpg", self.store.label(name))

    def read_depth(self, i: int) -> np.ndarray:
        name = f"rgbd/{self.ids[i]}.depth"
        data = self._read(name)
        shape = (self.depth_size[1], self.depth_size[0])
        return imageio.clean_depth(imageio.decode_lzfse(data, self.store.label(name), np.float32, shape))

    def read_confidence(self, i: int) -> np.ndarray | None:
        if not self.has_conf:
            return None
        name = f"rgbd/{self.ids[i]}.conf"
        return imageio.decode_lzfse(self._read(name), self.store.label(name), np.uint8,
                                    (self.depth_size[1], self.depth_size[0]))

    def files(self) -> list[Path]:
        if isinstance(self.store, _Zip):
            return [self.path]
        return [self.path / "metadata"] + [self.path / "rgbd" / f"{n}{k}" for n in self.ids
                                           for k in (".jpg", ".depth") + ((".conf",) if self.has_conf else ())]
