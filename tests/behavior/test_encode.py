"""The motion format, its checks, and the ego-centric windows: frames, shapes, round trips, crops."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from a2s_behavior.adapters.synthetic import simulate_world
from a2s_behavior.data import (
    Motion,
    MotionError,
    SceneGrid,
    check_motion,
    hold_last,
    load_motion,
    planar_pose,
    resample,
    save_motion,
)
from a2s_behavior.encode import (
    WindowSpec,
    body_features,
    crop_scenes,
    ego_frame,
    from_frame,
    make_windows,
    to_frame,
)


@pytest.fixture(scope="module")
def motions():
    return simulate_world(2, 120, seed=3, days=1)


def walker(n=40, fps=10.0, yaw=0.7) -> Motion:
    """A straight walk at 1 m/s along ``yaw`` from (1, 2), observer standing at (3, 3, 1.4)."""
    t = np.arange(n) / fps
    xyz = np.c_[1 + np.cos(yaw) * t, 2 + np.sin(yaw) * t, np.full(n, 0.3)]
    obs = np.tile([3.0, 3.0, 1.4], (n, 1, 1))
    return Motion("walker", t, planar_pose(xyz, np.full(n, yaw)), observers=obs)


def test_ego_round_trip_and_frame():
    m = walker()
    T = ego_frame(m.T_world_agent[[5, 20]])
    assert np.allclose(T[:, 2, 3], 0) and np.allclose(T[:, :3, 2], [0, 0, 1])  # on the floor, z up
    pts = np.random.default_rng(0).normal(size=(2, 9, 3))
    assert np.allclose(from_frame(T, to_frame(T, pts)), pts)
    ahead = m.root_xyz[[6, 21]][:, None]  # the next frame is straight ahead: +x of the ego frame
    local = to_frame(T, ahead)[:, 0]
    assert np.allclose(local, [[0.1, 0, 0.3], [0.1, 0, 0.3]], atol=1e-9)


def test_windows_shapes_and_content():
    spec = WindowSpec(past=4, future=10, fps=10.0, stride=3)
    w = make_windows([walker()], spec)
    assert len(w) == len(range(3, 40 - 10, 3))
    assert w.past.shape == (len(w), 4, 5) and w.path.shape == (len(w), 10, 5) and w.observer.shape == (len(w), 4, 1, 4)
    assert np.allclose(w.past[:, -1], [0, 0, 0.3, 1, 0], atol=1e-6)  # now: at the ego origin, facing +x
    assert np.allclose(w.goal[:, 0], 1.0, atol=1e-5) and np.allclose(w.goal[:, 1], 0, atol=1e-5)  # 1 s ahead
    obs_world = from_frame(w.T_world_ego, w.observer[..., :3].astype(float).reshape(len(w), -1, 3))
    assert np.allclose(obs_world, [3.0, 3.0, 1.4], atol=1e-5) and (w.observer[..., 3] == 1).all()
    world = make_windows([walker()], WindowSpec(4, 10, 10.0, 3, ego=False))
    assert np.allclose(world.path[..., :3], walker().root_xyz[world.frame[:, None] + np.arange(1, 11)], atol=1e-5)


def test_bones_in_their_root_frame(motions):
    m = motions[0]
    f = body_features(m, np.arange(3))
    assert f.shape == (3, 25 * 9)
    T = np.linalg.inv(m.T_world_agent[1]) @ m.bones[1, 4]
    assert np.allclose(f[1, 4 * 9: 5 * 9], np.r_[T[:3, 0], T[:3, 1], T[:3, 3]])


def test_scene_crop_matches_the_grid(motions):
    spec = WindowSpec(past=8, future=20, crop_cells=(16, 16, 4), crop_voxel=0.1)
    w = make_windows(motions, spec)
    idx = np.arange(0, len(w), 7)
    crop = crop_scenes(w, idx, spec).numpy()
    rng, agree = np.random.default_rng(0), []
    for b, i in enumerate(idx):
        scene = w.scenes[w.motion[i]]
        for _ in range(50):
            c = rng.integers(0, [16, 16, 4])
            local = np.r_[(c[:2] + 0.5 - 8) * 0.1, (c[2] + 0.5) * 0.1]
            p = w.T_world_now[i, :3, :3] @ local + w.T_world_now[i, :3, 3]
            cell = np.floor((p - scene.origin) / scene.voxel).astype(int)
            agree.append((crop[b, 0, c[0], c[1], c[2]] > 0.5) == bool(scene.occupancy[tuple(cell)]))
    assert np.mean(agree) > 0.95  # the rest: bilinear samples near an occupancy edge


def test_save_load_round_trip(tmp_path, motions):
    m = motions[0]
    back = load_motion(save_motion(m, tmp_path / "m.npz"))
    assert np.array_equal(back.bones, m.bones) and np.array_equal(back.scene.occupancy, m.scene.occupancy)
    assert back.name == m.name and back.source == str(tmp_path / "m.npz") and back.context is None
    mapped = replace(m, context=np.random.default_rng(0).random((len(m), 2, 4, 4)).astype(np.float16))
    back = load_motion(save_motion(mapped, tmp_path / "mapped.npz"))
    assert np.array_equal(back.context, mapped.context) and back.context.dtype == np.float16
    w = make_windows([back], WindowSpec(past=4, future=8))  # each window's map is its current frame's
    assert np.array_equal(w.context, mapped.context[w.frame])


def test_hold_last_never_looks_ahead():
    yaw = np.array([0.3, 0.5, 1.0, 2.0, 3.0, -1.0])
    valid = np.array([False, False, True, False, True, False])
    np.testing.assert_array_equal(hold_last(yaw, valid), [0.3, 0.5, 1.0, 1.0, 3.0, 3.0])
    for k in range(len(yaw)):  # changing later steps leaves step k alone
        later = yaw.copy()
        later[k + 1:] += 5.0
        assert hold_last(later, valid)[k] == hold_last(yaw, valid)[k]


def test_resample_halves_the_rate():
    m = walker(41, fps=20.0)
    r = resample(m, 10.0)
    assert len(r) == 21 and np.isclose(r.fps, 10.0)
    assert np.allclose(r.root_xyz, m.root_xyz[::2])


@pytest.mark.parametrize("damage, message", [
    (lambda m: m.T_world_agent.__setitem__((5, 0, 3), np.nan), "NaN or inf at 1 frame"),
    (lambda m: None, "shorter than one window"),
    (lambda m: m.timestamps.__imul__(2), "does not match the config's 10 Hz"),
    (lambda m: setattr(m, "scene", SceneGrid(np.zeros((4, 4, 2), np.uint8), np.zeros(3), 0.1)), "does not cover"),
])
def test_bad_input_is_named(damage, message):
    m = walker()
    damage(m)
    frames = 100 if message.startswith("shorter") else 20
    m.source = "walk.npz"
    with pytest.raises(MotionError, match=message) as e:
        check_motion(m, 10.0, frames)
    assert "walk.npz" in str(e.value)


def test_a_damaged_motion_file_is_named(tmp_path, motions):
    """A scene without its origin, or a newer format, is one error naming the file, not a KeyError."""
    z = dict(np.load(save_motion(motions[0], tmp_path / "m.npz")))
    for name, change, message in (("no-origin", {"scene_origin": None}, "not 'scene_origin'"),
                                  ("newer", {"format_version": np.array(99)}, "format version 99")):
        arrays = {k: v for k, v in {**z, **change}.items() if v is not None}
        np.savez(tmp_path / f"{name}.npz", **arrays)
        with pytest.raises(MotionError, match=message) as e:
            load_motion(tmp_path / f"{name}.npz")
        assert f"{name}.npz" in str(e.value)
