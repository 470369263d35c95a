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
    total = len(cloud.points)
    best = None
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
        height = -offset  # the plane's position along its normal
        if tilt < config.max_tilt_deg and fraction >= config.min_fraction and (best is None or height < best[1]):
            best = (n, height, fraction)
        cloud = cloud.select_by_index(inliers, invert=True)
    if best is None:
        return _frame(up, None, 0.0, "no floor plane found: z-up from the cameras' mean up direction, "
                                     "origin height unchanged")
    n, height, fraction = best
    return _frame(n, height, fraction, f"floor plane: {100 * fraction:.0f}% of the walkthrough's points")


def _frame(up: np.ndarray, height: float | None, fraction: float, note: str) -> Floor:
    T = np.eye(4)
    T[:3, :3] = rotation_between(up, np.array([0.0, 0.0, 1.0]))
    if height is not None:
        T[2, 3] = -height  # the floor at z = 0 (n·x = height before the rotation)
    return Floor(T, height is not None, up, fraction, note)
