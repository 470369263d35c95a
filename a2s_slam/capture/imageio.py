"""Decoding of the image and depth encodings captures use, with errors that name the file."""

from __future__ import annotations

import io
from pathlib import Path

import liblzfse
import numpy as np
from PIL import Image

from a2s_slam.errors import BadFrameError


def read_bytes(path: Path) -> bytes:
    """A frame's file as bytes; an unreadable one raises BadFrameError (ingest skips the frame)."""
    try:
        return Path(path).read_bytes()
    except OSError as e:
        raise BadFrameError(str(path), f"cannot be read ({e})") from None


def decode_rgb(data: bytes, name: str) -> np.ndarray:
    """JPEG/PNG bytes -> (H, W, 3) uint8; a truncated or corrupt file raises BadFrameError."""
    try:
        with Image.open(io.BytesIO(data)) as im:
            im.load()  # PIL raises on truncated data here (LOAD_TRUNCATED_IMAGES is off)
            return np.asarray(im.convert("RGB"))
    except Exception as e:  # PIL raises several types (OSError, SyntaxError, ValueError)
        raise BadFrameError(name, f"unreadable image ({e})") from None


def decode_png_depth(data: bytes, name: str, metres_per_unit: float, invalid=(0,)) -> np.ndarray:
    """16-bit PNG depth -> float32 metres; the ``invalid`` raw values become 0."""
    try:
        with Image.open(io.BytesIO(data)) as im:
            im.load()
            raw = np.asarray(im)
    except Exception as e:
        raise BadFrameError(name, f"unreadable depth image ({e})") from None
    if raw.ndim != 2:
        raise BadFrameError(name, f"depth image has shape {raw.shape}, expected a single 16-bit channel")
    depth = raw.astype(np.float32) * np.float32(metres_per_unit)
    depth[np.isin(raw, invalid)] = 0.0
    return depth


def decode_lzfse(data: bytes, name: str, dtype, shape: tuple[int, int]) -> np.ndarray:
    """lzfse-compressed raw array (Record3D .depth / .conf) -> array of ``shape``."""
    try:
        raw = liblzfse.decompress(data)
    except Exception as e:
        raise BadFrameError(name, f"not valid lzfse data ({e})") from None
    expected = int(np.prod(shape)) * np.dtype(dtype).itemsize
    if len(raw) != expected:
        raise BadFrameError(name, f"decompresses to {len(raw)} bytes, expected {expected} "
                                  f"({shape} {np.dtype(dtype).name})")
    return np.frombuffer(raw, dtype=dtype).reshape(shape).copy()


def encode_lzfse(array: np.ndarray) -> bytes:
    return liblzfse.compress(np.ascontiguousarray(array).tobytes())


def clean_depth(depth: np.ndarray) -> np.ndarray:
    """Float32 metres with every non-finite or non-positive value set to 0 (invalid)."""
    depth = np.asarray(depth, dtype=np.float32)
    bad = ~np.isfinite(depth) | (depth <= 0)
    if bad.any():
        depth = depth.copy()
        depth[bad] = 0.0
    return depth
