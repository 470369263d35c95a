"""Bone transforms: valid rigid transforms forming the declared 25-bone tree, rigid bone lengths."""

import numpy as np
import pytest

from a2s_slam.synth import agent
from a2s_slam.synth.rigid import pose, rot_z


def _check_tree(parents, names):
    assert len(parents) == len(names) == 25 and len(set(names)) == 25
    assert (parents == -1).sum() == 1 and parents[0] == -1
    assert all(0 <= p < i for i, p in enumerate(parents) if i > 0)  # parents come first: a connected tree
    reached = {0}
    for i, p in enumerate(parents):
        if p in reached:
            reached.add(i)
    assert reached == set(range(25))


def _check_rigid(T):
    R = T[..., :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    np.testing.assert_array_equal(T[..., 3, :], np.broadcast_to([0, 0, 0, 1.0], T[..., 3, :].shape))


def _check_constant_offsets(T_bones, parents):
    """Each child's joint sits at a fixed offset in its parent's frame across all frames."""
    for i, p in enumerate(parents):
        if p < 0:
            continue
        rel = np.linalg.inv(T_bones[:, p]) @ T_bones[:, i]
        np.testing.assert_allclose(rel[:, :3, 3], np.broadcast_to(rel[0, :3, 3], rel[:, :3, 3].shape), atol=1e-9)


def test_ground_truth_bones_form_the_declared_tree(agent_gt):
    _, gt = agent_gt
    parents, names = gt["bone_parents"], list(gt["bone_names"])
    _check_tree(parents, names)
    T = gt["T_world_bones"]
    assert T.shape == (len(gt["timestamps"]), 25, 4, 4)
    _check_rigid(T)
    _check_rigid(gt["T_world_agent"])
    _check_constant_offsets(T, parents)
    # the root bone stays over the agent's root and the body moves in the video
    root_rel = np.linalg.inv(gt["T_world_agent"]) @ T[:, 0]
    assert (np.abs(root_rel[:, :2, 3]) < 0.5).all()
    assert np.ptp(T[:, :, :3, 3], axis=0).max() > 0.01


@pytest.mark.parametrize("kind", ["cat", "dog", "person"])
def test_poses_of_every_body(kind):
    body = agent.make_body(kind)
    _check_tree(body.parents, body.names)
    rng = np.random.default_rng(1)
    states = [agent.PoseState(phase=rng.uniform(0, 6.3), speed=rng.uniform(0, 2) * body.walk_speed,
                              turn=rng.uniform(-2, 2), look_yaw=rng.uniform(-1, 1), t=float(k))
              for k in range(8)]
    states += [agent.PoseState(**{p: 1.0}) for p in ("sit", "lie", "eat")]
    T = np.stack([agent.pose_bones(body, pose(rot_z(0.4 * k), (k * 0.1, 1.0, 0.0)), s) for k, s in enumerate(states)])
    _check_rigid(T)
    _check_constant_offsets(T, body.parents)
    # standing still, the lowest ellipsoid point touches the floor
    rest = agent.pose_bones(body, np.eye(4), agent.PoseState())
    assert abs(agent._lowest_point(body, rest)) < 1e-9
    # walking moves the legs: the gait cycle changes the bones, speed zero does not
    a = agent.pose_bones(body, np.eye(4), agent.PoseState(phase=0.0, speed=body.walk_speed))
    b = agent.pose_bones(body, np.eye(4), agent.PoseState(phase=np.pi / 2, speed=body.walk_speed))
    c = agent.pose_bones(body, np.eye(4), agent.PoseState(phase=np.pi / 2, speed=0.0))
    legs = [i for i, n in enumerate(body.names) if any(k in n for k in ("upper_", "lower", "foot", "thigh", "shin"))]
    assert len(legs) >= 6
    assert np.abs(a[legs] - b[legs]).max() > 0.02 and np.abs(c[legs] - rest[legs]).max() < 1e-9
