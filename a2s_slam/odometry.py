"""Per-video odometry: KISS-ICP on depth back-projected to points, or the phone's own poses.

Steps for one video: points from each frame's depth -> track (KISS-ICP, or read the device
poses) -> choose keyframes by motion and overlap -> one relative pose per pair of consecutive
keyframes with its information from the ICP correspondences.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
from kiss_icp.config import KISSConfig
from kiss_icp.config.config import AdaptiveThresholdConfig, DataConfig, MappingConfig, RegistrationConfig
from kiss_icp.kiss_icp import KissICP

from a2s_slam.capture.workspace import StoredVideo
from a2s_slam.config import StrictModel
from a2s_slam.geometry import rotation_angle
from a2s_slam.log import progress
from a2s_slam.pointcloud import (
    IcpMethod,
    icp_information,
    icp_pyramid,
    overlap,
    points_from_depth,
    refine_icp,
    transform,
)


class OdometryConfig(StrictModel):
    use_device_poses: bool = True  # phone (ARKit) poses as odometry where the capture has them
    target_points: int = 15000  # depth pixels are subsampled on a regular grid to about this many points
    min_range: float = 0.1  # m
    max_range: float = 5.0  # m: indoor RGB-D, not LiDAR
    voxel_size: float = 0.05  # m, KISS-ICP map voxel
    max_points_per_voxel: int = 20
    initial_threshold: float = 0.1  # m, KISS-ICP's first correspondence threshold (LiDAR default: 2 m)
    min_motion: float = 0.01  # m, motion that updates KISS-ICP's adaptive threshold
    max_iterations: int = 10  # ICP iterations per frame
    threads: int = 2  # KISS-ICP's registration threads (results agree to well under a millimetre)
    keyframe_translation: float = 0.15  # m since the last keyframe
    keyframe_rotation_deg: float = 10.0
    keyframe_min_overlap: float = 0.7  # fraction of voxels shared with the last keyframe ...
    keyframe_overlap_voxel: float = 0.1  # m: ... at this voxel size (coarser than depth noise)
    point_sigma: float = 0.02  # m, std of one ICP residual, for the edge information
    effective_points: float = 3.0  # correspondences treated as independent: low, since odometry drifts more
    # than one pair's ICP fit says (on 7-Scenes, 3 gave ATE 5.5 cm where 100 gave 10 cm)
    information: Literal["point", "plane"] = "point"  # as LoopConfig.information, for the ICP edges
    refine_edges: bool = True  # refine each KISS-ICP keyframe-to-keyframe pose by ICP ...
    refine_voxels: list[float] = [0.02, 0.01]  # m: ... at these voxel sizes in turn (max distance 2x) ...
    # ... point to plane or generalized (plane to plane; on 7-Scenes at 1.5 cm, 3.9 cm ATE against 3.8: BENCHMARKS.md)
    refine_method: IcpMethod = "point_to_plane"
    # the same for edges from the phone's poses (ARKit is locally far more precise than ICP): 300 against 30
    # gave 1.0 against 1.1 cm on the Record3D halves and 1.1 against 1.4 cm on the synthetic demo
    device_effective_points: float = 300.0


@dataclass
class OdometryEdge:
    i: int  # keyframe index into the video's frames
    j: int
    T_ij: np.ndarray  # pose of frame j in frame i
    information: np.ndarray  # 6x6, GTSAM Pose3 order
    fitness: float  # fraction of points of j with a correspondence in i


@dataclass
class Odometry:
    T_odom_cam: np.ndarray  # (N, 4, 4), the first frame at the identity
    keyframes: np.ndarray  # (K,) frame indices
    edges: list[OdometryEdge]
    source: str  # "kiss-icp" or "device"
    seconds: float


def kiss_icp(config: OdometryConfig) -> KissICP:
    return KissICP(KISSConfig(
        data=DataConfig(max_range=config.max_range, min_range=config.min_range, deskew=False),
        mapping=MappingConfig(voxel_size=config.voxel_size, max_points_per_voxel=config.max_points_per_voxel),
        adaptive_threshold=AdaptiveThresholdConfig(initial_threshold=config.initial_threshold,
                                                   min_motion_th=config.min_motion),
        registration=RegistrationConfig(max_num_iterations=config.max_iterations, max_num_threads=config.threads)))


def frame_points(depth: np.ndarray, K_depth: np.ndarray, config: OdometryConfig) -> np.ndarray:
    """Camera-frame points of a frame's depth, subsampled and range-limited as odometry uses them."""
    h, w = depth.shape
    step = max(1, int(np.sqrt(h * w / config.target_points)))
    return points_from_depth(depth, K_depth, step, config.min_range, config.max_range)


def run_odometry(video: StoredVideo, config: OdometryConfig) -> Odometry:
    t0 = time.time()
    device = video.poses("device")
    use_device = config.use_device_poses and np.isfinite(device).all()
    tracker = None if use_device else kiss_icp(config)
    poses, keyframes, edges, kf_points, kf_pyramid = [], [], [], None, None
    with progress() as bar:
        task = bar.add_task(f"odometry {video.name}", total=len(video))
        for k in range(len(video)):
            points = frame_points(video.read_depth(k), video.frames[k].meta.K_depth, config)
            if use_device:  # phone poses, re-expressed relative to the first frame
                T = np.linalg.inv(device[0]) @ device[k]
            else:
                tracker.register_frame(points, np.zeros(len(points)))
                T = tracker.last_pose.copy()
            poses.append(T)
            if kf_points is None or _is_keyframe(poses[keyframes[-1]], T, kf_points, points, config):
                refine = config.refine_edges and not use_device  # the phone's poses are used as they are
                pyramid = icp_pyramid(points, config.refine_voxels) if refine else None
                if keyframes:
                    effective = config.device_effective_points if use_device else config.effective_points
                    edges.append(_edge(keyframes[-1], k, poses[keyframes[-1]], T, (kf_points, kf_pyramid),
                                       (points, pyramid), config, effective))
                keyframes.append(k)
                kf_points, kf_pyramid = points, pyramid
            bar.advance(task)
    return Odometry(np.array(poses), np.array(keyframes, dtype=np.int64), edges,
                    "device" if use_device else "kiss-icp", time.time() - t0)


def _is_keyframe(T_kf: np.ndarray, T: np.ndarray, kf_points, points, config: OdometryConfig) -> bool:
    """A new keyframe when the camera moved or turned enough, or sees too little of the last keyframe."""
    T_kf_cam = np.linalg.inv(T_kf) @ T
    if np.linalg.norm(T_kf_cam[:3, 3]) > config.keyframe_translation:
        return True
    if np.degrees(rotation_angle(T_kf_cam[:3, :3])) > config.keyframe_rotation_deg:
        return True
    return overlap(transform(T_kf_cam, points), kf_points, config.keyframe_overlap_voxel) < config.keyframe_min_overlap


def _edge(i, j, T_i, T_j, cloud_i, cloud_j, config: OdometryConfig, effective_points: float) -> OdometryEdge:
    """The edge between keyframes i and j; each cloud is (points, ICP pyramid or None)."""
    (points_i, pyramid_i), (points_j, pyramid_j) = cloud_i, cloud_j
    T_ij = np.linalg.inv(T_i) @ T_j
    if pyramid_i is not None:
        T_ij = refine_icp(pyramid_i, pyramid_j, T_ij, config.refine_voxels, config.refine_method)
    info, fitness = icp_information(points_i, points_j, T_ij, 3 * config.voxel_size, config.point_sigma,
                                    effective_points, config.information == "plane")
    return OdometryEdge(i, j, T_ij, info, fitness)
