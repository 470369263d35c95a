"""Depth maps to points, voxel overlap and ICP information matrices (numpy + Open3D)."""

from __future__ import annotations

from typing import Literal

import numpy as np
import open3d as o3d

from a2s_slam.geometry import adjoint


def points_from_depth(depth: np.ndarray, K: np.ndarray, step: int = 1, min_range: float = 0.0,
                      max_range: float = np.inf) -> np.ndarray:
    """(N, 3) float64 points in the camera frame (OpenCV axes) from every ``step``-th valid pixel."""
    v, u = np.mgrid[0:depth.shape[0]:step, 0:depth.shape[1]:step]
    z = depth[v, u].astype(np.float64)
    keep = (z > min_range) & (z < max_range)
    z, u, v = z[keep], u[keep], v[keep]
    return np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)


def transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


def voxel_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    """One int64 per occupied voxel (unique, sorted); coordinates within ±2^20 voxels of the origin."""
    ijk = np.floor(points / voxel).astype(np.int64) + (1 << 20)
    return np.unique((ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2])


def overlap(points_a: np.ndarray, points_b: np.ndarray, voxel: float) -> float:
    """Fraction of the voxels occupied by ``points_a`` that ``points_b`` also occupies (same frame)."""
    a = voxel_keys(points_a, voxel)
    return float(np.isin(a, voxel_keys(points_b, voxel), assume_unique=True).mean()) if len(a) else 0.0


def o3d_cloud(points: np.ndarray, normals_radius: float | None = None) -> o3d.geometry.PointCloud:
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if normals_radius is not None:
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=normals_radius, max_nn=30))
    return cloud


def icp_information(points_i: np.ndarray, points_j: np.ndarray, T_ij: np.ndarray, max_distance: float,
                    point_sigma: float, effective_points: float | None = None,
                    plane: bool = False) -> tuple[np.ndarray, float]:
    """Information (6x6, GTSAM Pose3 order, right perturbation of ``T_ij``) of the relative pose that maps
    ``points_j`` onto ``points_i``, from Open3D's point-to-point correspondences, and the fitness.

    Open3D perturbs the transform on the left (in frame i); a BetweenFactorPose3 on the right:
    Λ_right = Ad(T_ij)ᵀ Λ_left Ad(T_ij). Each correspondence is a residual of std ``point_sigma``; with
    ``effective_points`` the sum is rescaled to that many correspondences, since the residuals of
    neighbouring points are far from independent and the raw sum would be wildly over-confident.
    """
    source, target = o3d_cloud(points_j), o3d_cloud(points_i)
    fit = o3d.pipelines.registration.evaluate_registration(source, target, max_distance, T_ij)
    if plane:  # one residual per correspondence, along the target's normal (what point-to-plane ICP fits)
        target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * max_distance, max_nn=30))
        c = np.asarray(fit.correspondence_set)
        x = transform(T_ij, points_j[c[:, 0]]) if len(c) else np.zeros((0, 3))
        n = np.asarray(target.normals)[c[:, 1]] if len(c) else np.zeros((0, 3))
        J = np.hstack([np.cross(x, n), n])  # d(n . (exp(ξ) x - q)) / dξ, ξ = (ω, v) on the left
        info_left = 3.0 * J.T @ J  # three times: as much information as a point-to-point residual in all
    else:
        info_left = o3d.pipelines.registration.get_information_matrix_from_point_clouds(source, target, max_distance,
                                                                                        T_ij)
    if effective_points is not None and len(fit.correspondence_set):
        info_left = info_left * (effective_points / len(fit.correspondence_set))
    A = adjoint(T_ij)
    return A.T @ info_left @ A / point_sigma**2, float(fit.fitness)


def fit_quality(source: o3d.geometry.PointCloud, target: o3d.geometry.PointCloud, T: np.ndarray,
                max_distance: float) -> tuple[float, float]:
    """(fitness, inlier RMSE in m) of ``source`` under ``T`` against ``target``, as Open3D's ICP reports them."""
    fit = o3d.pipelines.registration.evaluate_registration(source, target, max_distance, T)
    return float(fit.fitness), float(fit.inlier_rmse)


def icp_cloud(points: np.ndarray, voxel: float) -> o3d.geometry.PointCloud:
    """Points downsampled to ``voxel`` with normals, as point-to-plane ICP's target (or source) needs."""
    cloud = o3d_cloud(points).voxel_down_sample(voxel)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=30))
    return cloud


def point_to_plane(source: o3d.geometry.PointCloud, target: o3d.geometry.PointCloud, T: np.ndarray,
                   max_distance: float, iterations: int = 30, tolerance: float = 1e-6):
    """Open3D point-to-plane ICP of ``source`` onto ``target`` from ``T``, stopping after ``iterations`` or
    once an iteration changes the fitness and the inlier RMSE by less than ``tolerance`` (relative; 1e-6 is
    Open3D's default); Open3D's RegistrationResult."""
    reg = o3d.pipelines.registration
    return reg.registration_icp(source, target, max_distance, T, reg.TransformationEstimationPointToPlane(),
                                reg.ICPConvergenceCriteria(tolerance, tolerance, iterations))


def icp_pyramid(points: np.ndarray, voxels: list[float]) -> list[o3d.geometry.PointCloud]:
    """The points at each voxel size of a coarse-to-fine refinement, with normals (each one computed once)."""
    return [icp_cloud(points, voxel) for voxel in voxels]


def generalized_icp(source: o3d.geometry.PointCloud, target: o3d.geometry.PointCloud, T: np.ndarray,
                    max_distance: float, iterations: int = 30, tolerance: float = 1e-6):
    """Open3D's generalized ICP of ``source`` onto ``target`` from ``T`` (Segal, Haehnel and Thrun, RSS
    2009: plane to plane, each point's covariance flat along its normal, so both clouds' surfaces count,
    not only the target's), stopping as ``point_to_plane`` does; Open3D's RegistrationResult."""
    reg = o3d.pipelines.registration
    return reg.registration_generalized_icp(source, target, max_distance, T,
                                            reg.TransformationEstimationForGeneralizedICP(),
                                            reg.ICPConvergenceCriteria(tolerance, tolerance, iterations))


ICP_METHODS = {"point_to_plane": point_to_plane, "generalized": generalized_icp}
IcpMethod = Literal["point_to_plane", "generalized"]


def refine_icp(pyramid_i: list, pyramid_j: list, T_ij: np.ndarray, voxels: list[float], method: IcpMethod,
               iterations: int = 30, tolerance: float = 1e-6) -> np.ndarray:
    """``T_ij`` (pose of j in i) refined coarse to fine: ICP (``method``, of ``ICP_METHODS``) of j's cloud
    onto i's at each voxel size of the pyramids (``icp_pyramid``) in turn, correspondences within twice
    the voxel, each stage stopping after ``iterations`` or at the relative ``tolerance``."""
    icp = ICP_METHODS[method]
    for target, source, voxel in zip(pyramid_i, pyramid_j, voxels, strict=True):
        T_ij = np.asarray(icp(source, target, T_ij, 2 * voxel, iterations, tolerance).transformation)
    return T_ij
