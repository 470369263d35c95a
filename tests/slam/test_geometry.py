"""Small geometry helpers, against GTSAM's own poses."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from a2s_slam.geometry import pose_difference


def test_pose_difference_is_the_motion_from_one_pose_to_the_other_in_metres_and_degrees():
    T_a = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.3, -0.2, 1.0), gtsam.Point3(1, 2, 3)).matrix()
    D = gtsam.Pose3(gtsam.Rot3.Rx(np.radians(30)), gtsam.Point3(0.3, 0.4, 0)).matrix()  # in a's frame
    assert pose_difference(T_a, T_a @ D) == pytest.approx((0.5, 30.0))
    assert pose_difference(T_a @ D, T_a) == pytest.approx((0.5, 30.0))  # the way back: as far, as much
    metres, degrees = pose_difference(T_a, D @ T_a)  # D applied in the world frame: the same turn, another distance
    assert degrees == pytest.approx(30.0) and metres > 1.0
