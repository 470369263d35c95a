"""Videos beyond a preset's plan (bench_robustness.py's): a chair moved only where it fits, the night
light darker and warmer than a day's, another room that is the home mirrored and recoloured, and an
extra video written with ground truth that records its light and layout."""

import numpy as np
import pytest

from a2s_slam.synth import home, render
from a2s_slam.synth.extra_videos import OTHER_ROOM_SEED, moved, night_light, other_room, write_extra_video
from a2s_slam.synth.generate import intrinsics, rng_for
from a2s_slam.synth.presets import get_preset
from a2s_slam.synth.rigid import pose

TINY = get_preset("tiny")
LOOK_EAST = pose(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), (1.5, 2.8, 1.3))  # camera z -> +x


def view(layout, light, room_seed=home.ROOM_SEED, T=LOOK_EAST):
    K, _ = intrinsics(TINY)
    K[0, 2] = (TINY.width - 1) / 2  # centred, so that a mirrored view is the image flipped left to right
    return render.render(home.home_primitives(layout, room_seed), K, TINY.width, TINY.height, T, light)


def test_a_chair_moves_only_where_it_fits():
    base = home.base_layout()
    out = moved(base, "chair_1", -0.7, -0.3, 0.8)
    (old,), (new,) = ([f for f in L if f.name == "chair_1"] for L in (base, out))
    assert (new.x - old.x, new.y - old.y, new.yaw - old.yaw) == pytest.approx((-0.7, -0.3, 0.8))
    assert [f for f in out if f.name != "chair_1"] == [f for f in base if f.name != "chair_1"]
    with pytest.raises(ValueError, match="overlaps something"):
        moved(base, "chair_1", -0.6, 0.0, 0.7)  # into the table
    with pytest.raises(KeyError, match="no object 'stool'"):
        moved(base, "stool", 0.1, 0.0, 0.0)


def test_the_night_is_darker_and_warmer_than_the_walkthroughs_day():
    day = view(home.base_layout(), home.sample_lighting(rng_for(0, 3, 0))).rgb.reshape(-1, 3).mean(0)
    night = view(home.base_layout(), night_light()).rgb.reshape(-1, 3).mean(0)
    assert (night < 0.7 * day).all()
    assert night[2] / night[0] < 0.8 * day[2] / day[0]  # orange: blue falls further than red


def test_the_other_room_is_the_home_mirrored_with_other_colours_and_walls():
    base, other = home.base_layout(), other_room(home.base_layout())
    for a, b in zip(base, other):
        assert (b.name, b.x, b.y, b.yaw) == (a.name, pytest.approx(home.ROOM[0] - a.x), a.y, -a.yaw)
        for pa, pb in zip(a.parts, b.parts):  # each part where the mirror puts it
            ca = (a.T_world @ np.array([*pa.centre, 1.0]))[:3]
            cb = (b.T_world @ np.array([*pb.centre, 1.0]))[:3]
            assert cb == pytest.approx([home.ROOM[0] - ca[0], ca[1], ca[2]])
            assert pb.albedo != pa.albedo
    light = home.sample_lighting(rng_for(0, 3, 0))
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    T = mirror @ LOOK_EAST @ np.diag([-1.0, 1.0, 1.0, 1.0])  # the mirrored camera (still right-handed)
    T[0, 3] += home.ROOM[0]
    a, b = view(base, light), view(other, light, OTHER_ROOM_SEED, T)
    assert np.abs(a.depth - b.depth[:, ::-1]).max() < 1e-6  # the same geometry, mirrored ...
    assert np.abs(a.rgb.astype(float) - b.rgb[:, ::-1]).mean() > 10  # ... that looks different (20 grey levels here)


def test_an_extra_video_is_written_with_its_light_layout_and_ground_truth(tmp_path):
    layout = moved(home.base_layout(), "chair_1", -0.7, -0.3, 0.8)
    folder = write_extra_video(tmp_path, TINY.model_copy(update={"frames": 3}), 0, "50_night", 50, 3, layout,
                               night_light())
    gt = np.load(folder / "ground_truth.npz")
    L = night_light()
    assert gt["light"] == pytest.approx([*L.sun_dir, *L.sun, *L.ambient, *L.lamp, L.exposure])
    assert int(gt["day"]) == 3 and len(gt["T_world_cam"]) == 3 and bool(gt["has_agent"])
    chair = list(gt["instance_names"]).index("chair_1")  # its parts stand where the chair was moved to
    seat = gt["prim_T_world"][gt["prim_object"] == chair][0]
    assert seat[:2, 3] == pytest.approx((2.8, 1.3)) and seat[2, 3] == pytest.approx(0.45)
    assert (folder / "metadata").is_file() and len(list((folder / "rgbd").glob("*.depth"))) == 3
