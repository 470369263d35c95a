"""Writes a video in the Record3D export layout, frame by frame:

``metadata`` (JSON: ``K`` column-major 3x3 of the RGB image, ``w``, ``h``, ``dw``, ``dh``, ``fps``,
``poses`` [qx, qy, qz, qw, tx, ty, tz] ARKit camera-to-world with camera axes x right, y up,
z backward, ``initPose``), ``rgbd/N.jpg``, ``rgbd/N.depth`` (lzfse float32 metres, row-major
dh x dw, 0 = invalid) and ``rgbd/N.conf`` (lzfse uint8 0/1/2)."""

import io
import json
from pathlib import Path

import liblzfse
import numpy as np
from PIL import Image

from a2s_slam.synth.rigid import quat_from_rot

GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])  # flips camera y and z; its own inverse


def arkit_pose(T_world_cam_cv: np.ndarray) -> list[float]:
    """[qx, qy, qz, qw, tx, ty, tz] of an OpenCV camera-to-world pose in ARKit camera axes."""
    T = T_world_cam_cv @ GL_FROM_CV
    return [float(v) for v in quat_from_rot(T[:3, :3])] + [float(v) for v in T[:3, 3]]


def encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


class Record3DWriter:
    def __init__(self, folder: Path, K_rgb: np.ndarray, rgb_size: tuple, depth_size: tuple, fps: float,
                 jpeg_quality: int = 92):
        self.folder, self.K, self.rgb_size, self.depth_size = Path(folder), K_rgb, rgb_size, depth_size
        self.fps, self.quality, self.poses = fps, jpeg_quality, []
        (self.folder / "rgbd").mkdir(parents=True, exist_ok=True)

    def add(self, rgb: np.ndarray, depth: np.ndarray, conf: np.ndarray, T_world_cam: np.ndarray):
        n = len(self.poses)
        assert rgb.shape == (self.rgb_size[1], self.rgb_size[0], 3) and rgb.dtype == np.uint8
        assert depth.shape == conf.shape == (self.depth_size[1], self.depth_size[0])
        rgbd = self.folder / "rgbd"
        (rgbd / f"{n}.jpg").write_bytes(encode_jpeg(rgb, self.quality))
        (rgbd / f"{n}.depth").write_bytes(liblzfse.compress(np.ascontiguousarray(depth, "<f4").tobytes()))
        (rgbd / f"{n}.conf").write_bytes(liblzfse.compress(np.ascontiguousarray(conf, np.uint8).tobytes()))
        self.poses.append(arkit_pose(T_world_cam))

    def close(self):
        meta = {"K": [float(v) for v in self.K.T.ravel()], "w": self.rgb_size[0], "h": self.rgb_size[1],
                "dw": self.depth_size[0], "dh": self.depth_size[1], "fps": self.fps, "poses": self.poses,
                "initPose": [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]}
        (self.folder / "metadata").write_text(json.dumps(meta))
