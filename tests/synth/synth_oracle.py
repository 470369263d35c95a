"""An independent oracle for the synthetic world's geometry, written from the ground-truth file's
plain arrays only (no renderer code): inside tests per shape, rays marched in small steps until
they enter a solid, then refined by bisection."""

import numpy as np


def load_gt(folder):
    """All arrays of a video's ground_truth.npz as a dict."""
    with np.load(folder / "ground_truth.npz") as f:
        return {k: f[k] for k in f.files}


def inside(kind: str, p: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Whether local points p (..., 3) are inside the solid (the room's solid is outside its box)."""
    if kind == "box":
        return (np.abs(p) <= size).all(axis=-1)
    if kind == "room":
        return (np.abs(p) >= size).any(axis=-1)
    if kind == "cylinder":
        return (p[..., 0] ** 2 + p[..., 1] ** 2 <= size[0] ** 2) & (np.abs(p[..., 2]) <= size[2])
    if kind == "ellipsoid":
        return ((p / size) ** 2).sum(axis=-1) <= 1.0
    raise ValueError(kind)


def scene_shapes(gt, frame: int | None = None, agent: bool = True) -> list[tuple]:
    """(kind, T_world_shape, size) for the home and, for a frame of an agent video, the bones."""
    shapes = [(str(k), T, s) for k, T, s in zip(gt["prim_kind"], gt["prim_T_world"], gt["prim_size"])]
    if agent and frame is not None and bool(gt["has_agent"]):
        for T_bone, c, r in zip(gt["T_world_bones"][frame], gt["bone_centres"], gt["bone_radii"]):
            T = T_bone.copy()
            T[:3, 3] = T_bone[:3, :3] @ c + T_bone[:3, 3]
            shapes.append(("ellipsoid", T, r))
    return shapes


def world_rays(K, T_world_cam, pixels_uv):
    """Origin and world directions (n, 3) with camera z = 1 for pixel coordinates (u = column, v = row)."""
    uv1 = np.column_stack([pixels_uv, np.ones(len(pixels_uv))])
    return T_world_cam[:3, 3], (np.linalg.solve(K, uv1.T).T) @ T_world_cam[:3, :3].T


def _any_inside(shapes, points):
    hit = np.zeros(points.shape[:-1], bool)
    for kind, T, size in shapes:
        hit |= inside(kind, (points - T[:3, 3]) @ T[:3, :3], size)
    return hit


def march_depth(shapes, K, T_world_cam, pixels_uv, t_max=12.0, step=0.002, t_min=0.05):
    """Camera z of the first solid each ray enters (inf when none before t_max)."""
    o, d = world_rays(K, T_world_cam, pixels_uv)
    ts = np.arange(t_min, t_max, step)
    out = np.full(len(d), np.inf)
    for i in range(len(d)):
        pts = o + ts[:, None] * d[i]
        hit = _any_inside(shapes, pts)
        if not hit.any():
            continue
        j = int(np.argmax(hit))
        lo, hi = (ts[j - 1] if j > 0 else t_min), ts[j]
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if _any_inside(shapes, (o + mid * d[i])[None])[0] else (mid, hi)
        out[i] = hi
    return out


def ellipsoid_hits(shapes, K, T_world_cam, pixels_uv) -> np.ndarray:
    """Camera z of the nearest ellipsoid hit per ray (closed form), inf if none."""
    o, d = world_rays(K, T_world_cam, pixels_uv)
    best = np.full(len(d), np.inf)
    for kind, T, size in shapes:
        if kind != "ellipsoid":
            continue
        ol = ((o - T[:3, 3]) @ T[:3, :3]) / size
        dl = (d @ T[:3, :3]) / size
        a, b, c = (dl**2).sum(1), 2 * dl @ ol, ol @ ol - 1
        disc = b * b - 4 * a * c
        t = (-b - np.sqrt(np.where(disc >= 0, disc, 0))) / (2 * a)
        best = np.where((disc >= 0) & (t > 0.05) & (t < best), t, best)
    return best


def distance_to_occupied(points_xy, occupancy, origin, cell) -> np.ndarray:
    """Distance on the floor from points (n, 2) to the nearest occupied cell's square."""
    rows, cols = np.nonzero(occupancy)
    centres = origin + (np.column_stack([cols, rows]) + 0.5) * cell
    out = np.empty(len(points_xy))
    for a in range(0, len(points_xy), 500):
        p = points_xy[a:a + 500, None, :]
        gap = np.maximum(np.abs(p - centres[None]) - cell / 2, 0)
        out[a:a + 500] = np.sqrt((gap**2).sum(-1)).min(1)
    return out
