"""The output layout, determinism, days, and that the generator imports nothing of the pipeline."""

import json
import subprocess
import sys

import liblzfse
import numpy as np
from synth_oracle import load_gt

from a2s_slam.synth import cli
from a2s_slam.synth.generate import generate
from a2s_slam.synth.presets import PRESETS, get_preset


def test_layout_and_metadata(tiny_world, tiny_info):
    names = [v["name"] for v in tiny_info["videos"]]
    assert names[0] == tiny_info["walkthrough"] == "00_walkthrough" and sorted(names) == names
    assert len(names) == 1 + PRESETS["tiny"].videos
    for v in tiny_info["videos"]:
        folder = tiny_world / v["name"]
        meta = json.loads((folder / "metadata").read_text())
        assert (meta["w"], meta["h"], meta["dw"], meta["dh"], meta["fps"]) == (96, 72, 96, 72, 10.0)
        assert len(meta["poses"]) == v["frames"] and all(len(p) == 7 for p in meta["poses"])
        gt = load_gt(folder)
        np.testing.assert_allclose(np.asarray(meta["K"]).reshape(3, 3).T, gt["K_rgb"])
        np.testing.assert_allclose(gt["timestamps"], np.arange(v["frames"]) / 10.0)
        depth = np.frombuffer(liblzfse.decompress((folder / "rgbd" / "0.depth").read_bytes()), "<f4")
        conf = np.frombuffer(liblzfse.decompress((folder / "rgbd" / "0.conf").read_bytes()), np.uint8)
        assert depth.size == conf.size == 96 * 72 and set(np.unique(conf)) <= {0, 1, 2}
        assert bool(gt["has_agent"]) != v["walkthrough"]
        assert gt["masks"].shape == (v["frames"], 72, 96) and gt["masks"].any() == (not v["walkthrough"])
        assert not (folder / "rgbd" / "ground_truth.npz").exists()
    assert not list(tiny_world.glob(".tmp_*"))


def test_camera_poses_follow_the_arkit_convention(tiny_world):
    """metadata poses = T_cv @ diag(1, -1, -1, 1) written as a quaternion and translation."""
    folder = tiny_world / "01_day01"
    meta = json.loads((folder / "metadata").read_text())
    gt = load_gt(folder)
    qx, qy, qz, qw, tx, ty, tz = meta["poses"][5]
    R = np.array([[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
                  [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
                  [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]])
    T_cv = gt["T_world_cam"][5]
    np.testing.assert_allclose(R, T_cv[:3, :3] @ np.diag([1.0, -1, -1]), atol=1e-12)
    np.testing.assert_allclose([tx, ty, tz], T_cv[:3, 3])
    # the camera is in the room, above the floor, and looks roughly level (world z up)
    assert 1.0 < T_cv[2, 3] < 1.7 and abs(T_cv[2, 2]) < 0.95


def test_days_differ_in_layout_and_light(tiny_world, tiny_info):
    gts = {v["name"]: load_gt(tiny_world / v["name"]) for v in tiny_info["videos"]}
    by_day = {}
    for v in tiny_info["videos"]:
        by_day.setdefault(v["day"], []).append(gts[v["name"]])
    assert sorted(by_day) == [0, 1, 2]
    moved = {d["day"]: d["moved"] for d in tiny_info["days"]}
    assert moved[0] == [] and any(moved[d] for d in (1, 2))
    for day in (1, 2):  # same day, same furniture; another day, moved furniture
        for gt in by_day[day]:
            np.testing.assert_array_equal(gt["prim_T_world"], by_day[day][0]["prim_T_world"])
        if moved[day]:
            assert not np.array_equal(by_day[day][0]["occupancy"], by_day[0][0]["occupancy"])
    lights = np.array([gt["light"] for gt in gts.values()])
    assert len(np.unique(lights.round(6), axis=0)) == len(lights)


def _files(root):
    return sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())


def test_same_seed_same_bytes_other_seed_other_world(tmp_path):
    preset = get_preset("tiny", videos=1, frames=6, walkthrough_frames=3)
    a, b, c = (generate(preset, tmp_path / n, seed=s) for n, s in (("a", 4), ("b", 4), ("c", 5)))
    assert a == b
    files = _files(tmp_path / "a")
    assert files == _files(tmp_path / "b") and len(files) > 20
    for f in files:
        if f.suffix == ".npz":  # zip members carry timestamps: compare the arrays
            ga, gb = load_gt(tmp_path / "a" / f.parent), load_gt(tmp_path / "b" / f.parent)
            assert ga.keys() == gb.keys()
            for k in ga:
                np.testing.assert_array_equal(ga[k], gb[k])
        else:
            assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    assert (tmp_path / "a" / "01_day01" / "rgbd" / "0.jpg").read_bytes() != \
        (tmp_path / "c" / "01_day01" / "rgbd" / "0.jpg").read_bytes()


def test_generator_imports_nothing_of_the_pipeline():
    code = ("import sys, a2s_slam.synth.cli, a2s_slam.synth.generate;"
            "print('\\n'.join(m for m in sys.modules if m.startswith('a2s')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert "a2s_slam.synth.generate" in out
    assert [m for m in out if m != "a2s_slam" and not m.startswith("a2s_slam.synth")] == []


def test_help_explains_itself(capsys):
    try:
        cli.main(["--help"])
    except SystemExit as e:
        assert e.code == 0
    text = capsys.readouterr().out
    for word in ("--preset", "--out", "--seed", "tiny", "demo", "month", "examples", "Record3D"):
        assert word in text


def test_biped_world(tmp_path):
    """The person preset goes through the same code paths: 25 bones, masks, policy labels."""
    generate(get_preset("tiny", videos=1, frames=8, walkthrough_frames=2, agent="person"), tmp_path, seed=2)
    gt = load_gt(tmp_path / "01_day01")
    assert str(gt["agent_kind"]) == "person" and gt["T_world_bones"].shape == (8, 25, 4, 4)
    assert "thigh_l" in list(gt["bone_names"]) and gt["mode"].shape == (8,)
