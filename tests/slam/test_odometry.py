"""Odometry on real slices (KISS-ICP on 7-Scenes depth, device poses on Record3D) and its edge information."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from support import SEVENSCENES, need

from a2s_slam.capture import open_capture
from a2s_slam.capture.ingest import IngestConfig, ingest
from a2s_slam.capture.workspace import Workspace
from a2s_slam.geometry import pose_difference, rotation_angle
from a2s_slam.loops import LoopConfig
from a2s_slam.odometry import OdometryConfig, run_odometry
from a2s_slam.pointcloud import icp_information, icp_pyramid, overlap, points_from_depth, refine_icp


def _aligned_errors(est: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Position errors after the first poses are made equal (odometry starts at the identity)."""
    A = gt[0] @ np.linalg.inv(est[0])
    return np.linalg.norm(np.einsum("ij,njk->nik", A, est)[:, :3, 3] - gt[:, :3, 3], axis=1)


def test_kiss_icp_odometry_on_a_7scenes_slice(sevenscenes_slice, tmp_path):
    ws = Workspace(tmp_path / "ws", create=True)
    ingest(ws, open_capture(sevenscenes_slice), "kitchen", IngestConfig(fps=0))  # 30 frames at 15 fps, 2 s
    video = ws.video("kitchen")
    odo = run_odometry(video, OdometryConfig())
    gt = video.poses("reference")
    assert odo.source == "kiss-icp" and odo.T_odom_cam.shape == (30, 4, 4)
    err = _aligned_errors(odo.T_odom_cam, gt)
    path = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum()
    assert path > 0.2  # the camera really moves in this slice
    assert err.max() < 0.05, f"drift {err.max():.3f} m over {path:.2f} m"  # stated bound: 5 cm over 2 s
    R_end = np.linalg.inv(gt[0, :3, :3] @ np.linalg.inv(odo.T_odom_cam[0, :3, :3])) @ gt[-1, :3, :3]
    assert np.degrees(rotation_angle(odo.T_odom_cam[-1, :3, :3].T @ R_end)) < 2.0
    # keyframes start at 0, are increasing, and consecutive ones are joined by one edge each
    assert odo.keyframes[0] == 0 and np.all(np.diff(odo.keyframes) > 0) and len(odo.keyframes) >= 2
    assert [(e.i, e.j) for e in odo.edges] == list(zip(odo.keyframes[:-1], odo.keyframes[1:]))
    def edge_error(T_ij, e):  # translation (m) of the edge against the reference's relative pose
        return np.linalg.norm((np.linalg.inv(np.linalg.inv(gt[e.i]) @ gt[e.j]) @ T_ij)[:3, 3])

    raw = [np.linalg.inv(odo.T_odom_cam[e.i]) @ odo.T_odom_cam[e.j] for e in odo.edges]
    for e, T in zip(odo.edges, raw):
        assert e.fitness > 0.5 and np.all(np.linalg.eigvalsh(e.information) > 0)
        assert np.linalg.norm((np.linalg.inv(T) @ e.T_ij)[:3, 3]) < 0.05  # refinement: a correction, not a jump
    refined_err = np.mean([edge_error(e.T_ij, e) for e in odo.edges])
    raw_err = np.mean([edge_error(T, e) for e, T in zip(odo.edges, raw)])
    assert refined_err < raw_err, f"refined edges {refined_err:.4f} m from the reference, tracker {raw_err:.4f} m"
    unrefined = run_odometry(video, OdometryConfig(refine_edges=False))
    for e, T in zip(unrefined.edges, raw):
        np.testing.assert_allclose(e.T_ij, T)  # without refinement an edge is the tracker's relative pose


def test_device_poses_are_the_odometry_where_present(record3d_slice, tmp_path):
    ws = Workspace(tmp_path / "ws", create=True)
    ingest(ws, open_capture(record3d_slice), "dance", IngestConfig())
    video = ws.video("dance")
    odo = run_odometry(video, OdometryConfig())
    device = video.poses("device")
    assert odo.source == "device"
    np.testing.assert_allclose(odo.T_odom_cam, np.linalg.inv(device[0]) @ device, atol=1e-12)
    assert run_odometry(video, OdometryConfig(use_device_poses=False)).source == "kiss-icp"


def test_both_icp_refinements_recover_a_perturbation_on_a_real_pair():
    """Generalized ICP at 1.5 cm (the loops' default, stopping at their tolerance) and point to plane at 2
    then 1 cm (the odometry edges') each bring a pose 2.9 cm and 2 deg off back to 7-Scenes' reference
    (good to about a centimetre); the method is really switched. Measured: 0.21 cm / 0.04 deg and
    0.17 cm / 0.05 deg (the loops at Open3D's default tolerance: 0.21 cm / 0.05 deg)."""
    source = open_capture(need(SEVENSCENES))

    def frame(k):
        i = source.ids.index(k)
        return points_from_depth(source.read_depth(i), source.meta(i).K_depth), source.meta(i).reference_pose

    (P_i, T_wi), (P_j, T_wj) = frame(0), frame(20)  # 0.67 s apart
    T_true = np.linalg.inv(T_wi) @ T_wj
    start = T_true @ gtsam.Pose3.Expmap(np.r_[np.radians([1.2, -1.2, 1.0]), [0.02, 0.015, -0.015]]).matrix()
    refined = {}
    loops, odometry = LoopConfig(), OdometryConfig()
    for method, voxels, stop in ((loops.icp_refine_method, loops.icp_refine_voxels,
                                  (loops.icp_iterations, loops.icp_refine_tolerance)),
                                 (odometry.refine_method, odometry.refine_voxels, ())):
        T = refine_icp(icp_pyramid(P_i, voxels), icp_pyramid(P_j, voxels), start, voxels, method, *stop)
        t, r = pose_difference(T_true, T)
        assert t < 0.01 and r < 0.5, (method, t, r)
        refined[method] = T
    assert set(refined) == {"generalized", "point_to_plane"}
    assert np.linalg.norm(refined["generalized"][:3, 3] - refined["point_to_plane"][:3, 3]) > 1e-5


def test_icp_information_matches_a_numeric_jacobian_in_gtsam_order():
    rng = np.random.default_rng(3)
    points_j = rng.uniform(-1, 1, (400, 3)) + [0, 0, 3]
    T_ij = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1, -0.2, 0.3), gtsam.Point3(0.2, -0.1, 0.05)).matrix()
    points_i = points_j @ T_ij[:3, :3].T + T_ij[:3, 3]  # exact correspondences (same index)
    info, fitness = icp_information(points_i, points_j, T_ij, max_distance=1e-6, point_sigma=0.01)
    assert fitness == 1.0
    # residual r(xi) = (T_ij * Exp(xi)) p_j - p_i, xi in GTSAM's (rotation, translation) order
    J = np.zeros((3 * len(points_j), 6))
    base = gtsam.Pose3(T_ij)
    for k in range(6):
        d = np.zeros(6)
        d[k] = 1e-6
        T = base.compose(gtsam.Pose3.Expmap(d)).matrix()
        J[:, k] = ((points_j @ T[:3, :3].T + T[:3, 3]) - points_i).ravel() / 1e-6
    np.testing.assert_allclose(info, J.T @ J / 0.01**2, rtol=1e-4, atol=1e-2 * np.abs(info).max() * 1e-3)


def test_point_to_plane_information_matches_a_numeric_jacobian_and_sees_a_corridor():
    """The point-to-plane information is 3 JᵀJ of the residuals along the target's normals (GTSAM order,
    right perturbation); in a corridor (floor and one wall) it has no information along the corridor,
    where point to point claims as much as anywhere."""
    rng = np.random.default_rng(4)
    x, y = rng.uniform(-1, 1, (2, 3000))
    floor = np.c_[3 * x, rng.uniform(-1, 0.7, 3000), np.zeros(3000)]  # apart from the wall: clean normals
    wall = np.c_[3 * y, np.ones(3000), rng.uniform(0.3, 2, 3000)]
    points_i = np.r_[floor, wall] + rng.normal(0, 1e-4, (6000, 3))
    T_ij = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.02, -0.01, 0.03), gtsam.Point3(0.1, -0.05, 0.02)).matrix()
    points_j = (points_i - T_ij[:3, 3]) @ T_ij[:3, :3]  # the same points in j's frame
    plane, _ = icp_information(points_i, points_j, T_ij, 0.05, 0.01, plane=True)
    point, _ = icp_information(points_i, points_j, T_ij, 0.05, 0.01)
    normals = np.r_[np.tile([0, 0, 1.0], (3000, 1)), np.tile([0, 1.0, 0], (3000, 1))]
    J = np.zeros((6000, 6))
    base = gtsam.Pose3(T_ij)
    for k in range(6):
        d = np.zeros(6)
        d[k] = 1e-6
        T = base.compose(gtsam.Pose3.Expmap(d)).matrix()
        J[:, k] = (((points_j @ T[:3, :3].T + T[:3, 3]) - points_i) * normals).sum(1) / 1e-6
    np.testing.assert_allclose(plane, 3 * J.T @ J / 0.01**2, rtol=1e-2, atol=1e-3 * np.abs(plane).max())
    along = np.r_[np.zeros(3), T_ij[:3, :3].T @ [1.0, 0, 0]]  # a slide along the corridor, in j's frame
    assert along @ plane @ along < 1e-3 * np.trace(plane[3:, 3:]) < along @ point @ along


def test_depth_backprojection_and_overlap():
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    depth = np.full((80, 100), 2.0, np.float32)
    depth[0, 0] = 0
    points = points_from_depth(depth, K)
    assert len(points) == 80 * 100 - 1
    np.testing.assert_allclose(points[np.argmin(np.abs(points[:, 0]) + np.abs(points[:, 1]))], [0, 0, 2])
    np.testing.assert_allclose(points[0], [(1 - 50) / 100 * 2, (0 - 40) / 100 * 2, 2])  # pixel (u=1, v=0)
    assert overlap(points, points, 0.05) == 1.0
    assert overlap(points, points + [10, 0, 0], 0.05) == 0.0
    assert overlap(points, points[points[:, 0] < 0], 0.05) == pytest.approx(0.5, abs=0.05)
