"""Gravity and floor: the scene frame is rotated so that z is up and the floor is z = 0."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from a2s_slam.config import StrictModel
from a2s_slam.pointcloud import o3d_cloud


class FloorConfig(StrictModel):
    enabled: bool = True
    voxel: float = 0.05  # m, points downsampled before RANSAC
    distance: float = 0.02  # m, RANSAC inlier distance to the plane
    max_tilt_deg: float = 30.0  # the floor's normal within this angle of the cameras' mean up direction
    min_fraction: float = 0.03  # the floor holds at least this fraction of the points
    max_planes: int = 6  # planes peeled off (walls, tables) while looking for the floor
    floor_band: float = 0.25  # m: the floor is the largest plane at most this far above the lowest
    # The chosen plane refit by least squares to every point within this distance of it, a few
    # times: RANSAC's plane is fit to a few samples, and its inliers may be one piece of the floor.
    refine_distance: float = 0.03  # m
    refine_iterations: int = 3


@dataclass
class Floor:
    T_scene_world: np.ndarray  # 4x4 applied to every registered pose
    found: bool
    normal_world: np.ndarray  # unit up direction in the pre-alignment frame
    inlier_fraction: float
    note: str


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit vector a to unit vector b."""
    v, c = np.cross(a, b), float(np.dot(a, b))
    if c < -1 + 1e-9:  # opposite: turn half a circle about any axis orthogonal to a
        axis = np.cross(a, [1, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def estimate_floor(points_world: np.ndarray, T_world_cams: np.ndarray, config: FloorConfig) -> Floor:
    """Lowest large plane whose normal is near the cameras' mean up (OpenCV: up is -y of the camera)."""
    up = -T_world_cams[:, :3, 1].mean(0)
    up /= np.linalg.norm(up)
    if not config.enabled:
        return _frame(up, None, 0.0, "floor estimation off: z-up from the cameras' mean up direction")
    o3d.utility.random.seed(0)  # RANSAC: the same plane every run
    cloud = o3d_cloud(points_world).voxel_down_sample(config.voxel)
    points = np.asarray(cloud.points).copy()  # all of them, for the refit (planes are peeled off below)
    total = len(points)
    candidates = []  # (normal, height, fraction) of every near-horizontal plane large enough
    for _ in range(config.max_planes):
        if len(cloud.points) < 100:
            break
        plane, inliers = cloud.segment_plane(config.distance, 3, 500)
        n = np.asarray(plane[:3]) / np.linalg.norm(plane[:3])
        offset = plane[3] / np.linalg.norm(plane[:3])
        if np.dot(n, up) < 0:
            n, offset = -n, -offset
        fraction = len(inliers) / total
        tilt = np.degrees(np.arccos(np.clip(np.dot(n, up), -1, 1)))
        if tilt < config.max_tilt_deg and fraction >= config.min_fraction:
            candidates.append((n, -offset, fraction))  # -offset: the plane's height along its normal
        cloud = cloud.select_by_index(inliers, invert=True)
    if not candidates:
        return _frame(up, None, 0.0, "no floor plane found: z-up from the cameras' mean up direction, "
                                     "origin height unchanged")
    # The floor: the largest of the planes near the lowest one (a slightly bent registration splits
    # the floor into pieces at a few cm; a table top is far higher).
    lowest = min(h for _, h, _ in candidates)
    best = max((c for c in candidates if c[1] <= lowest + config.floor_band), key=lambda c: c[2])
    n, height, fraction = refine_plane(points, *best, config)
    return _frame(n, height, fraction, f"floor plane: {100 * fraction:.0f}% of the walkthrough's points")


def refine_plane(points: np.ndarray, n: np.ndarray, height: float, fraction: float,
                 config: FloorConfig) -> tuple[np.ndarray, float, float]:
    """Least-squares plane (SVD) through the points within ``refine_distance`` of n·x = height,
    repeated; returns the normal (same side as n), height and the fraction of points it holds."""
    for _ in range(config.refine_iterations):
        near = points[np.abs(points @ n - height) < config.refine_distance]
        if len(near) < 3:
            break
        centre = near.mean(0)
        normal = np.linalg.svd(near - centre, full_matrices=False)[2][-1]
        n = normal if normal @ n > 0 else -normal
        height, fraction = float(centre @ n), len(near) / len(points)
    return n, height, fraction


def _frame(up: np.ndarray, height: float | None, fraction: float, note: str) -> Floor:
    T = np.eye(4)
    T[:3, :3] = rotation_between(up, np.array([0.0, 0.0, 1.0]))
    if height is not None:
        T[2, 3] = -height  # the floor at z = 0 (n·x = height before the rotation)
    return Floor(T, height is not None, up, fraction, note)
