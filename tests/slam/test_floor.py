"""The floor step: the whole floor, not the lowest piece of a slightly bent registration."""

from types import SimpleNamespace

import numpy as np

from a2s_slam.floor import FloorConfig, estimate_floor
from a2s_slam.pointcloud import transform
from a2s_slam.seeding import up_direction


def _room(rng):
    """A 4 x 4 m floor at z = 0 (5 mm noise), one corner of it registered 8 cm low and tilted 2
    degrees (another video placed slightly off), a wall and a table; cameras look level."""
    x, y = rng.uniform(-2, 2, (2, 40000))
    z = rng.normal(0, 0.005, x.shape)
    corner = (x > 1.0) & (y > 1.0)
    z[corner] += -0.08 + (x[corner] - 1.0) * np.tan(np.radians(2.0))
    wall = np.c_[rng.uniform(-2, 2, 8000), np.full(8000, 2.0), rng.uniform(0, 2.5, 8000)]
    table = np.c_[rng.uniform(-0.5, 0.5, 3000), rng.uniform(-0.5, 0.5, 3000), np.full(3000, 0.7)]
    cams = np.tile(np.eye(4), (4, 1, 1))
    cams[:, :3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # OpenCV: the camera's -y is world up
    return np.r_[np.c_[x, y, z], wall, table], cams


def test_floor_is_the_whole_floor_not_its_lowest_piece():
    points, cams = _room(np.random.default_rng(0))
    lowest = estimate_floor(points, cams, FloorConfig(floor_band=0.0, refine_iterations=0))
    floor = estimate_floor(points, cams, FloorConfig())
    tilt = lambda f: np.degrees(np.arccos(f.normal_world[2]))  # noqa: E731
    # the lowest large plane (the rule before) is the bent corner: 5 % of the points, 2 degrees off
    assert lowest.inlier_fraction < 0.1 and tilt(lowest) > 1.0
    # the largest plane near the lowest, refit to the points near it: the whole floor, level, at z = 0
    assert floor.inlier_fraction > 0.4
    assert tilt(floor) < 0.1
    assert abs(floor.T_scene_world[2, 3]) < 0.005


def test_the_localizers_up_follows_the_register_configs_floor():
    """The localizer's sampled cameras are oriented by the floor found with the config's settings (it
    used the default settings whatever the config said): with the floor off, or no plane within the
    tilt allowed, up is the cameras' mean up (here 10 degrees from the floor's normal)."""
    points, cams = _room(np.random.default_rng(1))
    tilt = np.radians(10.0)
    R = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    cams[:, :3, :3] = R @ cams[:, :3, :3]
    cam_up = -cams[0, :3, 1]
    walk = SimpleNamespace(odometry=SimpleNamespace(T_odom_cam=cams, keyframes=np.arange(4)),
                           keyframes=[SimpleNamespace(index=0, points=transform(np.linalg.inv(cams[0]), points))])
    angle = lambda a, b: np.degrees(np.arccos(np.clip(a @ b, -1, 1)))  # noqa: E731
    assert angle(up_direction(walk, FloorConfig()), np.array([0, 0, 1.0])) < 0.2
    for off in (FloorConfig(enabled=False), FloorConfig(max_tilt_deg=5.0)):
        assert angle(up_direction(walk, off), cam_up) < 1e-6
