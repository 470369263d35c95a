"""The motion format: what behaviour learning reads (docs/formats.md, "Motion").

One ``Motion`` is one continuous track of one agent: per frame its root ``T_world_agent`` (z up,
the agent faces its +x axis), optionally its bones (B × SE(3)) or joint positions, the positions of
the observers (the phone's camera, or other pedestrians; NaN where absent), timestamps; plus the
scene as a voxel grid. Reconstruction writes it, the adapters convert datasets to it, and
``check_motion`` refuses bad input before any training time is spent.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from a2s_slam.errors import A2SError

FORMAT_VERSION = 1
PER_FRAME = ("timestamps", "T_world_agent", "bones", "joints", "observers", "T_world_observer", "context")


class MotionError(A2SError):
    """A motion file or array cannot be used (NaNs, too short, wrong rate, scene does not cover it)."""


@dataclass
class SceneGrid:
    """Occupancy (X, Y, Z) in [0, 1] and optional feature channels (C, X, Y, Z); cell [i, j, k] spans
    ``origin + voxel * ([i, j, k], [i, j, k] + 1)`` in the world frame (metres)."""
    occupancy: np.ndarray
    origin: np.ndarray
    voxel: float
    features: np.ndarray | None = None

    @property
    def extent(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.asarray(self.origin, float)
        return lo, lo + self.voxel * np.array(self.occupancy.shape)

    def channels(self) -> np.ndarray:
        """(1 + C, X, Y, Z) float32: occupancy then the features."""
        occ = self.occupancy.astype(np.float32)[None]
        return occ if self.features is None else np.concatenate([occ, self.features.astype(np.float32)])


@dataclass
class Motion:
    """One agent's track (N frames). Poses are 4×4 float64 ``T_world_X``; positions in metres."""
    name: str
    timestamps: np.ndarray  # (N,) seconds
    T_world_agent: np.ndarray  # (N, 4, 4)
    bones: np.ndarray | None = None  # (N, B, 4, 4) T_world_bone
    joints: np.ndarray | None = None  # (N, J, 3) world positions
    observers: np.ndarray | None = None  # (N, M, 3) world positions, NaN where absent; first = the camera
    T_world_observer: np.ndarray | None = None  # (N, 4, 4) the camera, where known
    context: np.ndarray | None = None  # (N, ...) the surroundings in the agent's ego frame (ETH/UCY's history map)
    scene: SceneGrid | None = None
    source: str = ""  # the file (or dataset) it came from, for messages

    def __len__(self) -> int:
        return len(self.timestamps)

    @property
    def fps(self) -> float:
        dt = np.diff(self.timestamps)
        return float(1.0 / np.median(dt)) if len(dt) else 0.0

    @property
    def root_xyz(self) -> np.ndarray:
        return self.T_world_agent[:, :3, 3]

    @property
    def heading(self) -> np.ndarray:
        """(N,) yaw of the agent's +x axis on the floor."""
        return heading_of(self.T_world_agent)

    def frames(self, idx) -> Motion:
        """The motion at frames ``idx`` (a slice or indices); the scene is shared."""
        return replace(self, **{k: getattr(self, k)[idx] for k in PER_FRAME if getattr(self, k) is not None})

    def slice(self, start: int, stop: int) -> Motion:
        return self.frames(slice(start, stop))


def heading_of(T_world_x: np.ndarray) -> np.ndarray:
    """Yaw (rad) of each pose's +x axis projected on the floor (z up)."""
    x = T_world_x[..., :3, 0]
    return np.arctan2(x[..., 1], x[..., 0])


def hold_last(yaw: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``yaw`` where ``valid``, else its last valid value; before the first valid step, ``yaw`` as it is.
    Causal: the result at step k depends on steps <= k only (a window's ego frame is its last
    observed step's heading, so a later step must not shape it)."""
    idx = np.maximum.accumulate(np.where(valid, np.arange(len(yaw)), -1))
    return np.where(idx >= 0, yaw[np.maximum(idx, 0)], yaw)


def planar_pose(xyz: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(N, 4, 4) poses at ``xyz`` facing ``yaw`` about z: the root of agents known only by a position."""
    xyz, yaw = np.atleast_2d(xyz), np.atleast_1d(yaw)
    T = np.tile(np.eye(4), (len(xyz), 1, 1))
    c, s = np.cos(yaw), np.sin(yaw)
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, :3, 3] = xyz
    return T


# ------------------------------------------------------------------------------------- files

def save_motion(m: Motion, path: str | Path) -> Path:
    """Write ``m`` as one .npz (keys as in docs/formats.md)."""
    path = Path(path)
    arrays = {"format_version": np.array(FORMAT_VERSION), "name": np.array(m.name),
              "timestamps": m.timestamps, "T_world_agent": m.T_world_agent}
    for key in ("bones", "joints", "observers", "T_world_observer", "context"):
        if getattr(m, key) is not None:
            arrays[key] = getattr(m, key)
    if m.scene is not None:
        arrays.update(scene_occupancy=m.scene.occupancy, scene_origin=np.asarray(m.scene.origin, float),
                      scene_voxel=np.array(m.scene.voxel))
        if m.scene.features is not None:
            arrays["scene_features"] = m.scene.features
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".tmp_{path.name}")
    with open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)
    tmp.replace(path)
    return path


def load_motion(path: str | Path) -> Motion:
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise MotionError(f"{path}: motion file not found") from None
    except (OSError, ValueError) as e:
        raise MotionError(f"{path}: not a motion .npz ({e})") from None
    for key in ("timestamps", "T_world_agent"):
        if key not in z:
            raise MotionError(f"{path}: missing '{key}' (a motion file needs timestamps and T_world_agent; "
                              "see docs/formats.md)")
    version = int(z["format_version"]) if "format_version" in z else FORMAT_VERSION
    if version > FORMAT_VERSION:
        raise MotionError(f"{path}: motion format version {version}, newer than this a2s reads "
                          f"({FORMAT_VERSION}); update a2s")
    scene = None
    if "scene_occupancy" in z:
        missing = [k for k in ("scene_origin", "scene_voxel") if k not in z]
        if missing:
            raise MotionError(f"{path}: has 'scene_occupancy' but not {' or '.join(repr(k) for k in missing)} "
                              "(a scene grid needs its origin and voxel size; see docs/formats.md)")
        scene = SceneGrid(z["scene_occupancy"], z["scene_origin"], float(z["scene_voxel"]),
                          z.get("scene_features", None))
    get = {k: (z.get(k, None)) for k in ("bones", "joints", "observers", "T_world_observer", "context")}
    return Motion(name=str(z["name"]) if "name" in z else path.stem, timestamps=z["timestamps"],
                  T_world_agent=z["T_world_agent"], scene=scene, source=str(path), **get)


# ------------------------------------------------------------------------------------- checks

def check_motion(m: Motion, fps: float, frames_needed: int, rate_tolerance: float = 0.02) -> None:
    """Stop with a message naming the file and the problem: NaNs in the root, the body or the scene,
    a track shorter than one window, a rate other than ``fps``, a scene grid that does not cover the
    trajectory. Observers may be NaN (absent)."""
    where = m.source or m.name
    n = len(m)
    if m.T_world_agent.shape != (n, 4, 4):
        raise MotionError(f"{where}: T_world_agent has shape {m.T_world_agent.shape}, expected ({n}, 4, 4)")
    for key in ("T_world_agent", "bones", "joints", "timestamps"):
        a = getattr(m, key)
        if a is not None and not np.isfinite(a).all():
            bad = np.nonzero(~np.isfinite(a.reshape(len(a), -1)).all(1))[0]
            raise MotionError(f"{where}: '{key}' has NaN or inf at {len(bad)} frame(s), first {int(bad[0])}; "
                              "fill or cut those frames before training")
    if n < frames_needed:
        raise MotionError(f"{where}: {n} frames, shorter than one window ({frames_needed} frames = past + future); "
                          "drop this track or use a shorter window")
    dt = np.diff(m.timestamps)
    if (dt <= 0).any():
        raise MotionError(f"{where}: timestamps are not increasing (frame {int(np.argmax(dt <= 0)) + 1})")
    if abs(m.fps - fps) > rate_tolerance * fps or np.abs(dt - 1.0 / fps).max() > 0.5 / fps:
        raise MotionError(f"{where}: frame rate {m.fps:.3g} Hz (steps {dt.min():.3g}-{dt.max():.3g} s) does not "
                          f"match the config's {fps:g} Hz; resample it (a2s_behavior.data.resample) or set fps")
    if m.scene is not None:
        if not np.isfinite(m.scene.occupancy).all():
            raise MotionError(f"{where}: the scene grid has NaN cells")
        lo, hi = m.scene.extent
        xy = m.root_xyz[:, :2]
        out = (xy < lo[:2]) | (xy > hi[:2])
        if out.any():
            i = int(np.nonzero(out.any(1))[0][0])
            raise MotionError(f"{where}: the scene grid ({lo[:2].round(2)} to {hi[:2].round(2)} m) does not cover "
                              f"the trajectory: frame {i} is at {xy[i].round(2)}; write a larger grid")


# ------------------------------------------------------------------------------------- resampling

def resample(m: Motion, fps: float) -> Motion:
    """``m`` at ``fps``: positions interpolated linearly, rotations by slerp, from its first timestamp."""
    t0, t1 = m.timestamps[0], m.timestamps[-1]
    t = t0 + np.arange(int(np.floor((t1 - t0) * fps + 1e-6)) + 1) / fps

    def poses(T: np.ndarray) -> np.ndarray:
        shape = T.shape  # (N, ..., 4, 4)
        flat = T.reshape(len(T), -1, 4, 4)
        out = np.tile(np.eye(4), (len(t), flat.shape[1], 1, 1))
        for b in range(flat.shape[1]):
            rot = Rotation.from_matrix(flat[:, b, :3, :3])
            out[:, b, :3, :3] = Slerp(m.timestamps, rot)(t).as_matrix()
            out[:, b, :3, 3] = _lerp(m.timestamps, flat[:, b, :3, 3], t)
        return out.reshape((len(t),) + shape[1:])

    return replace(
        m, timestamps=t, T_world_agent=poses(m.T_world_agent),
        bones=poses(m.bones) if m.bones is not None else None,
        joints=_lerp(m.timestamps, m.joints, t) if m.joints is not None else None,
        observers=_lerp(m.timestamps, m.observers, t) if m.observers is not None else None,
        T_world_observer=poses(m.T_world_observer) if m.T_world_observer is not None else None,
        context=_lerp(m.timestamps, m.context.astype(np.float32), t) if m.context is not None else None)


def _lerp(src_t: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Linear interpolation along axis 0 (NaN where either neighbour is NaN)."""
    i = np.clip(np.searchsorted(src_t, t, side="right") - 1, 0, len(src_t) - 2)
    w = ((t - src_t[i]) / (src_t[i + 1] - src_t[i])).reshape((-1,) + (1,) * (values.ndim - 1))
    return (1 - w) * values[i] + w * values[i + 1]
