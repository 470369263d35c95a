"""Featuremetric refinement on a real 7-Scenes pair: it recovers a known perturbation."""

import gtsam
import numpy as np
import torch
from support import SEVENSCENES, need

from a2s_slam.capture import open_capture
from a2s_slam.featuremetric import FeaturemetricConfig, dense_features, refine, se3_exp
from a2s_slam.geometry import pose_difference


def _frame(source, k: int):
    """RGB, depth (m) and reference pose of 7-Scenes frame number ``k``, through the capture adapter."""
    i = source.ids.index(k)
    return source.read_rgb(i).decode(), source.read_depth(i), source.meta(i).reference_pose


def test_se3_exp_is_gtsams_expmap():
    xi = np.array([0.3, -0.2, 0.1, 0.5, -1.0, 2.0])
    assert np.allclose(se3_exp(torch.tensor(xi)).numpy(), gtsam.Pose3.Expmap(xi).matrix(), atol=1e-12)
    assert np.allclose(se3_exp(torch.zeros(6, dtype=torch.float64)).numpy(), np.eye(4))


def test_refinement_recovers_a_perturbation_on_a_real_pair():
    source = open_capture(need(SEVENSCENES))
    (rgb_i, depth_i, T_wi), (rgb_j, _, T_wj) = _frame(source, 0), _frame(source, 20)  # 0.67 s apart
    K, K_depth = source.meta(0).K_rgb, source.meta(0).K_depth
    T_true = np.linalg.inv(T_wi) @ T_wj
    config = FeaturemetricConfig()
    fi, fj = dense_features(rgb_i, config), dense_features(rgb_j, config)
    assert tuple(fi.map.shape) == (64, 60, 80)  # 64 channels at 1/8 of 640 x 480
    perturbation = gtsam.Pose3.Expmap(np.r_[np.radians([1.2, -1.2, 1.0]), [0.02, 0.015, -0.015]]).matrix()
    start = T_true @ perturbation  # 2.0 deg, 2.9 cm off

    result = refine(fi, fj, depth_i, K, K, start, config, K_depth)

    t0, r0 = pose_difference(T_true, start)
    t1, r1 = pose_difference(T_true, result.T_ij)
    assert t0 > 0.025 and r0 > 1.9
    # the reference poses themselves are good to about a centimetre (KinectFusion)
    assert t1 < 0.01 and r1 < 0.5, f"{100 * t1:.2f} cm, {r1:.2f} deg after refinement"
    assert result.converged and result.cost_final < result.cost_initial
    assert result.inliers > 0.8 * result.points
    assert np.allclose(result.information, result.information.T)
    assert np.all(np.linalg.eigvalsh(result.information) > 0)
