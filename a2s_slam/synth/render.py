"""Analytic ray casting of the primitives (vectorised numpy, CPU).

A pixel (row v, column u) looks along K^-1 [u, v, 1] (pixel centres at integer coordinates). That
direction has camera z = 1, so the ray parameter of a hit is its depth (camera z), not its range.
Each primitive is only tested on the rays inside the screen rectangle of its bounding sphere.
"""

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from a2s_slam.synth.home import Lighting
from a2s_slam.synth.primitives import Primitive
from a2s_slam.synth.textures import albedo, room_albedo

NEAR = 0.05  # metres; nothing closer than this to the camera is seen


@dataclass
class RenderOut:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 camera z in metres, 0 where nothing is hit
    index: np.ndarray  # (H, W) int32 index of the primitive hit, -1 for none
    cos_incidence: np.ndarray  # (H, W) float32 |cos| of the angle between ray and surface normal


@lru_cache(maxsize=8)
def _pixel_rays(K_bytes: bytes, width: int, height: int) -> np.ndarray:
    K = np.frombuffer(K_bytes, dtype=np.float64).reshape(3, 3)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)
    return pix @ np.linalg.inv(K).T  # (H, W, 3), z = 1


def pixel_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Camera-frame ray directions (H, W, 3) with z = 1."""
    return _pixel_rays(np.ascontiguousarray(K, dtype=np.float64).tobytes(), width, height)


# ---------------------------------------------------------------- ray-shape intersections (local frame)

def _slabs(o, d, h):
    """Entry and exit ray parameters of an axis-aligned box (half extents h) for rays o + t d."""
    t_in, t_out = None, None
    for k in range(3):
        dk = d[:, k]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / np.where(dk == 0, 1e-30, dk)
        t1, t2 = (-h[k] - o[k]) * inv, (h[k] - o[k]) * inv
        lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
        t_in = lo if t_in is None else np.maximum(t_in, lo)
        t_out = hi if t_out is None else np.minimum(t_out, hi)
    return t_in, t_out


def hit_box(o, d, size):
    t_in, t_out = _slabs(o, d, size)
    return np.where((t_in <= t_out) & (t_in > NEAR), t_in, np.inf)


def hit_room(o, d, size):
    _, t_out = _slabs(o, d, size)  # seen from inside: where the ray leaves the box
    return np.where(t_out > NEAR, t_out, np.inf)


def hit_ellipsoid(o, d, size):
    o_, d_ = o / size, d / size
    a = d_[:, 0] ** 2 + d_[:, 1] ** 2 + d_[:, 2] ** 2
    b = 2.0 * d_ @ o_
    c = o_ @ o_ - 1.0
    disc = b * b - 4 * a * c
    t = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
    return np.where((disc >= 0) & (t > NEAR), t, np.inf)


def hit_cylinder(o, d, size):
    r, hh = size[0], size[2]
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2.0 * (o[0] * d[:, 0] + o[1] * d[:, 1])
    c = o[0] ** 2 + o[1] ** 2 - r * r
    disc = b * b - 4 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
        side = (disc >= 0) & (a > 0) & (t_side > NEAR) & (np.abs(o[2] + t_side * d[:, 2]) <= hh)
        t_cap = (np.sign(o[2]) * hh - o[2]) / d[:, 2]
    x, y = o[0] + t_cap * d[:, 0], o[1] + t_cap * d[:, 1]
    cap = (abs(o[2]) > hh) & (t_cap > NEAR) & (x * x + y * y <= r * r)
    return np.minimum(np.where(side, t_side, np.inf), np.where(cap, t_cap, np.inf))


HIT = {"room": hit_room, "box": hit_box, "ellipsoid": hit_ellipsoid, "cylinder": hit_cylinder}


def normal_local(kind: str, p: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Outward unit normals (inward for the room) at local surface points (n, 3)."""
    if kind == "ellipsoid":
        n = p / size**2
    elif kind == "cylinder":
        radial = np.hypot(p[:, 0], p[:, 1]) / size[0]
        cap = np.abs(p[:, 2]) / size[2] > radial
        n = np.where(cap[:, None], np.stack([0 * radial, 0 * radial, np.sign(p[:, 2])], 1),
                     np.stack([p[:, 0], p[:, 1], 0 * radial], 1))
    else:
        q = p / size
        axis = np.argmax(np.abs(q), axis=1)
        n = np.zeros_like(p)
        n[np.arange(len(p)), axis] = np.sign(q[np.arange(len(p)), axis])
        if kind == "room":
            n = -n
    return n / np.linalg.norm(n, axis=1, keepdims=True)


# ---------------------------------------------------------------- the frame

def screen_rects(prims: list[Primitive], T_cam_world, K, width, height) -> np.ndarray:
    """(P, 4) pixel windows (r0, r1, c0, c1) containing each primitive's image; r0 = r1 when unseen."""
    centres = np.array([p.T_world[:3, 3] for p in prims]) @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    radius = np.array([p.bounding_radius for p in prims])
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    corners = centres[:, None, :] + radius[:, None, None] * signs  # (P, 8, 3) bounding cube
    z = np.maximum(corners[..., 2], NEAR)
    u = K[0, 0] * corners[..., 0] / z + K[0, 2]
    v = K[1, 1] * corners[..., 1] / z + K[1, 2]
    rects = np.stack([np.floor(v.min(1)), np.ceil(v.max(1)) + 1, np.floor(u.min(1)), np.ceil(u.max(1)) + 1], 1)
    rects = np.clip(rects, 0, [height, height, width, width]).astype(int)
    straddles = centres[:, 2] - radius <= NEAR  # the camera is inside or beside the cube: test every ray
    rects[straddles] = (0, height, 0, width)
    hidden = (centres[:, 2] + radius < NEAR) | (rects[:, 0] >= rects[:, 1]) | (rects[:, 2] >= rects[:, 3])
    rects[hidden] = 0
    return rects


def cast(prims: list[Primitive], K, width: int, height: int, T_world_cam):
    """Nearest hit per pixel: (depth (H, W) with inf for none, primitive index (H, W), world rays)."""
    R_wc, cam = T_world_cam[:3, :3], T_world_cam[:3, 3]
    rays = pixel_rays(K, width, height) @ R_wc.T
    depth = np.full((height, width), np.inf)
    index = np.full((height, width), -1, np.int32)
    rects = screen_rects(prims, np.linalg.inv(T_world_cam), K, width, height)
    for k in np.nonzero(rects[:, 1] > rects[:, 0])[0]:
        prim = prims[k]
        r0, r1, c0, c1 = rects[k]
        R, pos = prim.T_world[:3, :3], prim.T_world[:3, 3]
        d_local = rays[r0:r1, c0:c1].reshape(-1, 3) @ R
        t = HIT[prim.kind]((cam - pos) @ R, d_local, prim.size).reshape(r1 - r0, c1 - c0)
        zb, ib = depth[r0:r1, c0:c1], index[r0:r1, c0:c1]
        nearer = t < zb
        zb[nearer] = t[nearer]
        ib[nearer] = k
    return depth, index, rays


def render(prims: list[Primitive], K, width: int, height: int, T_world_cam, light: Lighting) -> RenderOut:
    """RGB, depth, primitive index and incidence of one view."""
    depth, index, rays = cast(prims, K, width, height, T_world_cam)
    cam = T_world_cam[:3, 3]
    flat_idx, flat_t, flat_d = index.ravel(), depth.ravel(), rays.reshape(-1, 3)
    order = np.argsort(flat_idx, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(np.bincount(flat_idx + 1, minlength=len(prims) + 1))])
    sel = order[bounds[1]:]  # every pixel that hit something, grouped by primitive
    counts = np.diff(bounds[1:])
    seen = np.nonzero(counts)[0]
    p_world = cam + flat_t[sel, None] * flat_d[sel]
    p_local, n_world = np.empty_like(p_world), np.empty_like(p_world)
    n_local = np.empty_like(p_world)
    for k in seen:  # surface point and normal in each primitive's frame
        a, b = bounds[k + 1] - bounds[1], bounds[k + 2] - bounds[1]
        prim = prims[k]
        R, pos = prim.T_world[:3, :3], prim.T_world[:3, 3]
        p_local[a:b] = (p_world[a:b] - pos) @ R
        n_local[a:b] = normal_local(prim.kind, p_local[a:b], prim.size)
        n_world[a:b] = n_local[a:b] @ R.T
    d = flat_d[sel]
    cos_inc = np.zeros(height * width, np.float32)
    cos_inc[sel] = np.abs(np.einsum("ij,ij->i", n_world, d)) / np.linalg.norm(d, axis=1)
    colour = _albedo(prims, seen, counts, p_local, n_local, p_world)
    emissive = np.repeat([prims[k].emissive for k in seen], counts[seen])
    to_lamp = np.asarray(light.lamp_pos) - p_world
    dist = np.linalg.norm(to_lamp, axis=1)
    lamp = np.maximum(np.einsum("ij,ij->i", n_world, to_lamp) / dist, 0) / (1 + dist**2 / 6)
    sun = np.maximum(n_world @ -np.asarray(light.sun_dir), 0)
    light_rgb = (np.asarray(light.ambient) + sun[:, None] * np.asarray(light.sun)
                 + lamp[:, None] * np.asarray(light.lamp))
    light_rgb[emissive] = 1.1
    rgb = np.zeros((height * width, 3), np.float32)
    rgb[sel] = colour * light_rgb * light.exposure
    rgb8 = (np.clip(rgb, 0, 1) ** (1 / 2.2) * 255 + 0.5).astype(np.uint8).reshape(height, width, 3)
    depth32 = np.where(np.isfinite(depth), depth, 0).astype(np.float32)
    return RenderOut(rgb8, depth32, index, cos_inc.reshape(height, width))


def _albedo(prims, seen, counts, p_local, n_local, p_world) -> np.ndarray:
    """Albedo of every hit pixel, evaluated once per texture pattern over all shapes that use it."""
    per_px = lambda values: np.repeat(np.asarray(values), counts[seen], axis=0)  # noqa: E731
    pattern = per_px([prims[k].pattern for k in seen])
    base = per_px([prims[k].albedo for k in seen])
    scale = per_px([prims[k].scale for k in seen])
    seed = per_px([prims[k].seed for k in seen])
    along = per_px([int(np.argmax(prims[k].size)) for k in seen])
    out = np.zeros((len(p_local), 3), np.float32)
    for name in np.unique(pattern):
        m = pattern == name
        if name == "room":
            room = next(prims[k] for k in seen if prims[k].pattern == "room")
            out[m] = room_albedo(p_world[m] - room.T_world[:3, 3] + room.size, n_local[m], room.seed)
        else:
            out[m] = albedo(str(name), p_local[m], base[m], scale[m], seed[m], along[m])
    return out
