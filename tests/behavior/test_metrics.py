"""The metric code on hand-computed examples."""

import numpy as np

from a2s_behavior.evaluate import (
    body_error,
    final_error,
    goal_error,
    orientation_error,
    path_error,
)


def test_goal_and_path_min_over_k():
    goal = np.array([[0.0, 0.0, 0.0]])
    goal_k = np.array([[[3.0, 4.0, 0.0], [0.0, 1.0, 0.0]]])  # distances 5 and 1
    assert np.allclose(goal_error(goal_k, goal), [1.0])
    path = np.zeros((1, 2, 5))
    path_k = np.zeros((1, 2, 2, 5))
    path_k[0, 0, :, 0] = [1.0, 3.0]  # mean 2, final 3
    path_k[0, 1, :, 1] = [2.5, 0.5]  # mean 1.5, final 0.5
    assert np.allclose(path_error(path_k, path), [1.5])
    assert np.allclose(final_error(path_k, path), [0.5])  # min over K taken per metric


def test_orientation_wraps():
    path = np.zeros((1, 1, 5))
    path[..., 3] = 1.0  # heading 0
    path_k = np.zeros((1, 1, 1, 5))
    path_k[..., 3], path_k[..., 4] = np.cos(-3.0), np.sin(-3.0)  # 3 rad the other way
    assert np.allclose(orientation_error(path_k, path), [3.0])
    path[..., 3], path[..., 4] = np.cos(3.0), np.sin(3.0)
    assert np.allclose(orientation_error(path_k, path), [2 * np.pi - 6.0])  # across ±π


def test_body_bones_angle_and_joint_distance():
    R = np.eye(3)
    a = 0.3
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    bone = lambda M: np.r_[M[:, 0], M[:, 1], [0, 0, 0]]
    truth = np.concatenate([bone(R), bone(R)])[None, None]  # (1, T=1, 2 bones × 9)
    pred = np.concatenate([bone(Rz), bone(R)])[None, None, None]  # one bone 0.3 rad off
    assert np.allclose(body_error(pred, truth, "bones"), [0.15])
    joints = np.zeros((1, 1, 6))
    pred_j = np.zeros((1, 1, 1, 6))
    pred_j[..., 0], pred_j[..., 5] = 0.2, 0.4  # joint 0 0.2 m off, joint 1 0.4 m off
    assert np.allclose(body_error(pred_j, joints, "joints"), [0.3])
