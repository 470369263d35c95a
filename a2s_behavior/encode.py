"""Windows and the ego-centric encoding: everything expressed in the agent's frame at the current time.

A window at frame t of a motion holds the past (frames t-P+1..t) and the future (t+1..t+F). The ego
frame ``T_world_ego`` sits on the floor under the agent at time t, its x axis along the agent's
heading, z up. Per window:

    past      (P, 5)  root position (x, y, z) and heading (cos, sin), ego frame
    path      (F, 5)  the same over the future (the path the path denoiser predicts)
    goal      (3,)    the root position at the end of the future (path[-1, :3])
    body      (F, D)  per future frame the body in that frame's own root frame: bones as 6-D rotation +
                      translation (B × 9), or joint positions (J × 3)
    observer  (P, M, 4) observers' past positions, ego frame, plus a presence flag (0 where absent)
    scene     (C, X, Y, Z) the scene grid resampled on an ego-aligned crop (done per batch: ``crop_scenes``)

The world-frame variant (an ablation) uses the identity instead of the ego rotation and translation
for every quantity; its scene crop stays centred on the agent (axis-aligned), as a crop must.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
import torch.nn.functional as F

from a2s_behavior.data import Motion, check_motion, heading_of, planar_pose


@dataclass(frozen=True)
class WindowSpec:
    past: int = 8
    future: int = 56
    fps: float = 10.0
    stride: int = 1  # frames between consecutive windows
    ego: bool = True  # False: the world-frame ablation
    crop_cells: tuple = (64, 64, 8)  # x, y, z cells of the scene crop
    crop_voxel: float = 0.1  # metres

    @property
    def frames(self) -> int:
        return self.past + self.future


def ego_frame(T_world_agent: np.ndarray) -> np.ndarray:
    """(..., 4, 4) frames on the floor under each pose, x along its heading, z up."""
    T = np.asarray(T_world_agent)
    xyz = T[..., :3, 3].reshape(-1, 3) * np.array([1.0, 1.0, 0.0])
    return planar_pose(xyz, heading_of(T).reshape(-1)).reshape(T.shape)


def to_frame(T_world_ego: np.ndarray, points_world: np.ndarray) -> np.ndarray:
    """Points (B, ..., 3) in the world -> in each window's frame (B, 4, 4)."""
    R, t = T_world_ego[:, :3, :3], T_world_ego[:, :3, 3]
    shape = points_world.shape
    p = points_world.reshape(shape[0], -1, 3) - t[:, None]
    return np.einsum("bji,bnj->bni", R, p).reshape(shape)


def from_frame(T_world_ego: np.ndarray, points_ego: np.ndarray) -> np.ndarray:
    """Inverse of ``to_frame``."""
    R, t = T_world_ego[:, :3, :3], T_world_ego[:, :3, 3]
    shape = points_ego.shape
    p = np.einsum("bij,bnj->bni", R, points_ego.reshape(shape[0], -1, 3)) + t[:, None]
    return p.reshape(shape)


def heading_in(T_world_ego: np.ndarray, yaw_world: np.ndarray) -> np.ndarray:
    """(B, T) world yaws -> (B, T, 2) cos/sin relative to each window's frame."""
    rel = yaw_world - heading_of(T_world_ego)[:, None]
    return np.stack([np.cos(rel), np.sin(rel)], -1)


def body_features(m: Motion, frames: np.ndarray) -> np.ndarray:
    """(len(frames), D): the body in each frame's own root frame (bones: 6-D rotation + translation)."""
    T_agent_world = np.linalg.inv(m.T_world_agent[frames])
    if m.bones is not None:
        T = np.einsum("nij,nbjk->nbik", T_agent_world, m.bones[frames])
        return np.concatenate([T[..., :3, 0], T[..., :3, 1], T[..., :3, 3]], -1).reshape(len(frames), -1)
    if m.joints is not None:
        p = np.einsum("nij,nbj->nbi", T_agent_world[:, :3, :3], m.joints[frames]) + T_agent_world[:, None, :3, 3]
        return p.reshape(len(frames), -1)
    return np.zeros((len(frames), 0))


@dataclass
class Windows:
    """Every window of a set of motions, encoded (numpy float32), plus what crops the scene."""
    past: np.ndarray
    path: np.ndarray
    body: np.ndarray
    observer: np.ndarray
    T_world_ego: np.ndarray  # (N, 4, 4) the frame the window is expressed in (identity: world variant)
    T_world_now: np.ndarray  # (N, 4, 4) the agent's ego frame at time t (where the scene is cropped)
    motion: np.ndarray  # (N,) index into the motions
    frame: np.ndarray  # (N,) the current frame t
    scenes: list  # per motion: SceneGrid or None
    body_kind: str  # "bones", "joints" or "none"
    context: np.ndarray | None = None  # (N, ...) float16: the motions' ``context`` at the current frame

    def __len__(self) -> int:
        return len(self.frame)

    @property
    def goal(self) -> np.ndarray:
        return self.path[:, -1, :3]

    def take(self, idx) -> Windows:
        idx = np.asarray(idx)
        return Windows(self.past[idx], self.path[idx], self.body[idx], self.observer[idx], self.T_world_ego[idx],
                       self.T_world_now[idx], self.motion[idx], self.frame[idx], self.scenes, self.body_kind,
                       None if self.context is None else self.context[idx])


def make_windows(motions: list[Motion], spec: WindowSpec, max_observers: int = 1) -> Windows:
    """All windows (every ``spec.stride`` frames) of ``motions``, after checking each one."""
    parts, kinds, contexts = [], set(), []
    for i, m in enumerate(motions):
        check_motion(m, spec.fps, spec.frames)
        kinds.add("bones" if m.bones is not None else "joints" if m.joints is not None else "none")
        t = np.arange(spec.past - 1, len(m) - spec.future, spec.stride)
        parts.append(_encode_motion(m, t, spec, max_observers) + (np.full(len(t), i), t))
        contexts.append(None if m.context is None else m.context[t])
    if len(kinds) > 1:
        raise ValueError(f"motions mix body kinds {sorted(kinds)}; train on one kind at a time")
    cols = [np.concatenate(c) for c in zip(*parts)]
    return Windows(*cols[:6], cols[6], cols[7], [m.scene for m in motions], kinds.pop(), _contexts(contexts, motions))


def _contexts(contexts: list, motions: list[Motion]) -> np.ndarray | None:
    """The windows' context features, one array (None where no motion has any; all or none must)."""
    missing = [m.source or m.name for m, c in zip(motions, contexts) if c is None]
    if len(missing) == len(motions):
        return None
    if missing:
        raise ValueError(f"{missing[0]} and {len(missing) - 1} other motion(s) have no context features where "
                         "the others have: give every motion the same features, or none")
    return np.concatenate(contexts).astype(np.float16)


def window_at(m: Motion, t: int, spec: WindowSpec, max_observers: int = 1) -> Windows:
    """The window at frame ``t`` for sampling: the past must exist, the future need not (where it is
    missing, its "truth" repeats the last frame and means nothing)."""
    check_motion(m, spec.fps, spec.past)
    if not spec.past - 1 <= t < len(m):
        raise ValueError(f"{m.source or m.name}: frame {t} needs {spec.past - 1} frames before it (has {len(m)})")
    idx = np.minimum(np.arange(t + spec.future + 1), len(m) - 1)
    padded = replace(m.frames(idx), timestamps=m.timestamps[0] + np.arange(len(idx)) / spec.fps)
    kind = "bones" if m.bones is not None else "joints" if m.joints is not None else "none"
    cols = _encode_motion(padded, np.array([t]), spec, max_observers)
    context = None if m.context is None else m.context[[t]].astype(np.float16)
    return Windows(*cols, np.zeros(1, int), np.array([t]), [m.scene], kind, context)


def _encode_motion(m: Motion, t: np.ndarray, spec: WindowSpec, max_observers: int):
    P, Fu = spec.past, spec.future
    now = ego_frame(m.T_world_agent[t])
    T_ego = now if spec.ego else np.tile(np.eye(4), (len(t), 1, 1))
    past_i = t[:, None] + np.arange(-P + 1, 1)
    fut_i = t[:, None] + np.arange(1, Fu + 1)

    def track(idx):
        xyz = to_frame(T_ego, m.root_xyz[idx])
        return np.concatenate([xyz, heading_in(T_ego, m.heading[idx])], -1)

    body = body_features(m, fut_i.reshape(-1)).reshape(len(t), Fu, -1)
    obs = np.zeros((len(t), P, max_observers, 4))
    if m.observers is not None:
        o = m.observers[past_i][:, :, :max_observers]  # (N, P, M, 3)
        present = np.isfinite(o).all(-1)
        o_ego = to_frame(T_ego, np.nan_to_num(o))
        k = o.shape[2]
        obs[:, :, :k, :3] = np.where(present[..., None], o_ego, 0.0)
        obs[:, :, :k, 3] = present
    f32 = np.float32
    return (track(past_i).astype(f32), track(fut_i).astype(f32), body.astype(f32), obs.astype(f32),
            T_ego, now)


def place_of(T_world_now: np.ndarray) -> np.ndarray:
    """(N, 4) float32 inputs of ω_w: each window's ego frame in the world, x, y and its heading's cos, sin."""
    T = np.asarray(T_world_now)
    return np.concatenate([T[:, :2, 3], T[:, :2, 0]], -1).astype(np.float32)


def crop_scenes(w: Windows, idx: np.ndarray, spec: WindowSpec, channels: int | None = None) -> torch.Tensor:
    """(len(idx), C, X, Y, Z) scene crops around each window's agent, aligned with its ego frame (the
    world variant: axis-aligned), trilinearly resampled; zeros outside the grid or without a scene."""
    nx, ny, nz = spec.crop_cells
    v = spec.crop_voxel
    axes = [(np.arange(n) + 0.5 - n / 2) * v for n in (nx, ny)] + [(np.arange(nz) + 0.5) * v]
    local = torch.from_numpy(np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)).float()
    frames = w.T_world_now[idx] if spec.ego else _translation_only(w.T_world_now[idx])
    frames = torch.from_numpy(frames).float()
    first = next((s for s in w.scenes if s is not None), None)
    c = channels or (first.channels().shape[0] if first is not None else 1)
    out = torch.zeros(len(idx), c, nx, ny, nz)
    for mi in np.unique(w.motion[idx]):
        scene = w.scenes[mi]
        if scene is None:
            continue
        sel = torch.from_numpy(np.nonzero(w.motion[idx] == mi)[0])
        lo, hi = (torch.from_numpy(e).float() for e in scene.extent)
        pts = local @ frames[sel, :3, :3].transpose(1, 2) + frames[sel, None, :3, 3]  # crop cells in the world
        g = (pts - lo) / (hi - lo) * 2 - 1  # [-1, 1] across the grid (align_corners=False)
        # grid_sample indexes (D, H, W) = (X, Y, Z) with coordinates ordered (W, H, D) = (z, y, x)
        g = g.flip(-1).view(len(sel), nx, ny, nz, 3)
        vol = torch.from_numpy(scene.channels()).unsqueeze(0).expand(len(sel), -1, -1, -1, -1)
        out[sel] = F.grid_sample(vol, g, mode="bilinear", padding_mode="zeros", align_corners=False)
    return out


def _translation_only(T: np.ndarray) -> np.ndarray:
    out = np.tile(np.eye(4), (len(T), 1, 1))
    out[:, :3, 3] = T[:, :3, 3]
    return out
