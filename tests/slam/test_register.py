"""Registration end to end on real slices: two 7-Scenes videos are placed, a video of another scene is not."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from support import RECORD3D, SEVENSCENES, link_slice, need

from a2s_slam.capture import open_capture
from a2s_slam.capture.ingest import IngestConfig, ingest
from a2s_slam.capture.workspace import Workspace
from a2s_slam.evaluate import align, registration_errors
from a2s_slam.pipeline import RegisterConfig, register
from a2s_slam.registration_store import load_registration


def _kitchen(tmp_path, name, frames):
    src = need(SEVENSCENES)
    out = tmp_path / name
    link_slice([src / "camera-intrinsics.txt"] + [src / f"frame-{n:06d}.{k}" for n in frames
                                                   for k in ("color.jpg", "depth.png", "pose.txt")], out)
    return out


# day2's loops with walk all come from its first keyframe: one viewpoint, which by default does not place a
# video (test_register_states.py); these 2-s clips let one view place it, as a user may for short clips
WALK = {"walkthrough": "walk", "loops": {"placement_baseline_m": 0.0}}


@pytest.fixture(scope="module")
def registered(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("register")
    ws = Workspace(tmp / "ws", create=True)
    # two "videos" of the same kitchen, 2 s each, 3 s apart in the original sequence
    for name, frames in (("walk", range(0, 60, 2)), ("day2", range(90, 150, 2))):
        ingest(ws, open_capture(_kitchen(tmp, name, frames)), name, IngestConfig())
    dance = tmp / "dance"  # a different room entirely
    src = need(RECORD3D)
    dance.mkdir()
    (dance / "metadata").symlink_to(src / "metadata")
    link_slice([src / "rgbd" / f"{n}{k}" for n in range(0, 90) for k in (".jpg", ".depth", ".conf")], dance / "rgbd")
    ingest(ws, open_capture(dance), "office", IngestConfig())
    report = register(ws, RegisterConfig(**WALK))
    return ws, report


def test_same_scene_videos_are_placed_within_bounds(registered):
    ws, report = registered
    regs = load_registration(ws)
    assert regs["walk"].state == "registered" and regs["day2"].state == "registered"
    assert report["videos"]["day2"]["accepted_loops"] >= 1
    # every frame of both videos against the ground truth, after one rigid alignment
    est = np.concatenate([regs[n].T_world_cam for n in ("walk", "day2")])
    gt = np.concatenate([ws.video(n).poses("reference") for n in ("walk", "day2")])
    assert np.isfinite(est).all()
    result = registration_errors(ws)  # the captures' own reference poses
    assert result["frames"] == len(est)
    assert result["ate_rmse_m"] < 0.05
    assert all(v["rotation_deg"] < 3.0 for n, v in result["videos"].items() if n != "office")
    assert result["videos"]["office"]["state"] == "unregistered"
    # the evaluation itself, checked by hand: one rigid alignment, then position errors
    A = np.asarray(result["alignment"])
    err = np.linalg.norm(np.einsum("ij,njk->nik", A, est)[:, :3, 3] - gt[:, :3, 3], axis=1)
    assert np.sqrt((err**2).mean()) == pytest.approx(result["ate_rmse_m"])


def test_other_scene_is_reported_unregistered_with_a_reason(registered):
    ws, report = registered
    office = load_registration(ws)["office"]
    assert office.state == "unregistered" and office.reason
    assert np.isnan(office.T_world_cam).all()
    assert report["videos"]["office"]["accepted_loops"] == 0


def test_scene_frame_is_gravity_aligned(registered):
    ws, report = registered
    gravity = np.loadtxt(SEVENSCENES / "gravity-direction.txt")  # in the dataset's world frame
    regs = load_registration(ws)
    gt, est = ws.video("walk").poses("reference")[0], regs["walk"].T_world_cam[0]
    # gravity seen from the first camera: from the dataset, and from our scene frame (down is -z)
    g_cam_truth = gt[:3, :3].T @ gravity
    g_cam_ours = est[:3, :3].T @ np.array([0, 0, -1.0])
    angle = np.degrees(np.arccos(np.clip(g_cam_truth @ g_cam_ours / np.linalg.norm(g_cam_truth), -1, 1)))
    assert angle < 5.0, f"gravity off by {angle:.1f} deg ({report['floor']['note']})"


def test_report_and_outputs(registered):
    ws, report = registered
    saved = json.loads((ws.path / "registration" / "report.json").read_text())
    assert saved["edges"]["odometry"] >= 1 and saved["edges"]["candidates"] >= saved["edges"]["verified"]
    assert set(saved["videos"]) == {"walk", "day2", "office"}
    g2o = (ws.path / "registration" / "graph.g2o").read_text()
    assert g2o.count("VERTEX_SE3:QUAT") == sum(s["keyframes"] for n, s in saved["odometry"].items() if n != "office")
    runs = ws.db.execute("SELECT status FROM runs WHERE stage = 'register'").fetchall()
    assert [r[0] for r in runs] == ["done"]


def test_second_session_reuses_everything_and_agrees(registered):
    ws, report = registered
    first = load_registration(ws)
    again = register(ws, RegisterConfig(**WALK))
    assert again["timings_s"]["odometry"] < 0.5 * report["timings_s"]["odometry"]  # cached, not recomputed
    for name in ("walk", "day2"):
        np.testing.assert_allclose(load_registration(ws)[name].T_world_cam, first[name].T_world_cam, atol=1e-6)


def test_alignment_recovers_a_known_rigid_transform():
    rng = np.random.default_rng(1)
    ref = np.stack([np.eye(4)] * 20)
    for k in range(20):
        ref[k, :3, :3] = gtsam_rot(rng.normal(size=3) * 0.3)
        ref[k, :3, 3] = rng.normal(size=3)
    A = np.eye(4)
    A[:3, :3], A[:3, 3] = gtsam_rot([0.3, -1.0, 2.0]), [1.0, 2.0, -0.5]
    est = np.einsum("ij,njk->nik", np.linalg.inv(A), ref)
    np.testing.assert_allclose(align(est, ref), A, atol=1e-9)
    # the rotation follows the orientations: positions on a line (which fix no rotation about it) do not matter
    line = est.copy()
    line[:, :3, 3] = np.linspace(0, 1, 20)[:, None] * [1.0, 0.5, 0.2]
    np.testing.assert_allclose(align(line, np.einsum("ij,njk->nik", A, line)), A, atol=1e-9)


def gtsam_rot(w) -> np.ndarray:
    import gtsam
    return gtsam.Rot3.Expmap(np.asarray(w, dtype=float)).matrix()


def test_shipped_register_config_is_the_default():
    from pathlib import Path

    import yaml
    from pydantic import BaseModel

    from a2s_slam.config import load_config
    shipped = Path(__file__).resolve().parents[2] / "configs" / "register.yaml"
    assert load_config(RegisterConfig, shipped) == RegisterConfig()

    def keys(model: BaseModel, prefix=""):  # every key of a config, nested sections as "a.b"
        for name in type(model).model_fields:
            value = getattr(model, name)
            yield from keys(value, f"{prefix}{name}.") if isinstance(value, BaseModel) else [prefix + name]

    def written(tree: dict, prefix=""):
        for name, value in tree.items():
            yield from written(value, f"{prefix}{name}.") if isinstance(value, dict) else [prefix + name]
    # every key is written out (docs/registration.md says so), none left to the defaults
    assert sorted(written(yaml.safe_load(shipped.read_text()))) == sorted(keys(RegisterConfig()))


def test_adding_a_video_later_equals_registering_all_at_once(registered, tmp_path):
    batch_ws, _ = registered
    ws = Workspace(tmp_path / "ws", create=True)
    for name in ("walk", "day2", "office"):  # same sources as the batch workspace, in the same order
        source = ws.path.parent / name
        shutil.copytree(Path(batch_ws.video_row(name, "complete")["source"]), source, symlinks=True)
        ingest(ws, open_capture(source), name, IngestConfig())
        first_session = register(ws, RegisterConfig(**WALK))
    assert set(first_session["videos"]) == {"walk", "day2", "office"}
    batch, incremental = load_registration(batch_ws), load_registration(ws)
    for name in ("walk", "day2"):
        np.testing.assert_allclose(incremental[name].T_world_cam, batch[name].T_world_cam, atol=1e-6)
    assert incremental["office"].state == batch["office"].state == "unregistered"


def test_registration_recording_verifies_and_holds_the_graph(registered):
    import subprocess

    from a2s_slam.viz import record_registration, view_command
    ws, _ = registered
    rrd = record_registration(ws, ws.path / "recordings" / "registration.rrd")
    exe = view_command(rrd, web=False)[0]
    assert subprocess.run([exe, "rrd", "verify", str(rrd)], capture_output=True).returncode == 0
    printed = subprocess.run([exe, "rrd", "print", str(rrd)], capture_output=True, text=True).stdout
    for entity in ("scene/graph/odometry", "scene/graph/loop", "scene/videos/walk/trajectory",
                   "scene/videos/day2/keyframes", "scene/videos/office/state"):
        assert entity in printed


def test_a_false_loop_in_the_pipeline_is_rejected_and_reported(registered, tmp_path, monkeypatch):
    """A confidently wrong loop (one metre and 30 degrees off) slipped past verification between two
    frames of the walkthrough: odometry contradicts it, so the graph rejects it, the report lists it as
    rejected, and the placement stays what it was without it."""
    import a2s_slam.pipeline as pipeline
    from a2s_slam.loops import Verification

    batch_ws, _ = registered
    ws_dir = tmp_path / "ws"
    shutil.copytree(batch_ws.path, ws_dir)
    ws = Workspace(ws_dir)
    walk = load_registration(ws)["walk"]
    a, b = 0, int(walk.keyframes[-1])
    true_T = np.linalg.inv(walk.T_world_cam[a]) @ walk.T_world_cam[b]
    wrong = np.eye(4)
    wrong[:3, :3], wrong[:3, 3] = gtsam_rot([0.0, np.radians(30), 0.0]), [1.0, 0.0, 0.0]
    real_verify = pipeline.verify_pairs

    def verify_with_a_false_loop(*args, **kwargs):
        return real_verify(*args, **kwargs) + [Verification(a, b, True, "", true_T @ wrong, np.eye(6) * 1e4,
                                                            {"injected": True})]

    monkeypatch.setattr(pipeline, "verify_pairs", verify_with_a_false_loop)
    report = register(ws, RegisterConfig(**WALK))
    injected = [lp for lp in report["loops"] if lp.get("injected")]
    assert len(injected) == 1 and not injected[0]["accepted"]
    assert injected[0]["residual_m"] > 0.5
    assert report["edges"]["rejected_loops"] >= 1
    for name in ("walk", "day2"):
        np.testing.assert_allclose(load_registration(ws)[name].T_world_cam[:, :3, 3],
                                   load_registration(batch_ws)[name].T_world_cam[:, :3, 3], atol=0.01)


def test_settings_that_only_place_videos_reuse_the_verdicts(registered, tmp_path, monkeypatch):
    import a2s_slam.pipeline as pipeline

    batch_ws, _ = registered
    shutil.copytree(batch_ws.path, tmp_path / "ws")
    ws = Workspace(tmp_path / "ws")

    def no_verification(*args, **kwargs):
        raise AssertionError("a pair was verified again")

    monkeypatch.setattr(pipeline, "verify", no_verification)
    config = RegisterConfig(**WALK)
    config.loops.placement_tolerance_m = 0.2
    config.loops.min_placement_support = 1
    assert pipeline.verification_hash(config) == pipeline.verification_hash(RegisterConfig())
    register(ws, config)  # every verdict from the cache
    report = register(ws, RegisterConfig(walkthrough="walk"))  # the default: day2's one view does not place it
    assert report["videos"]["day2"]["state"] == "unregistered"
    assert report["videos"]["day2"]["reason"].startswith("its 2 agreeing loops all see it from one viewpoint")
    config.loops.min_icp_fitness = 0.6  # a verification setting: a new verdict cache
    assert pipeline.verification_hash(config) != pipeline.verification_hash(RegisterConfig())
    clouds = RegisterConfig()
    clouds.odometry.max_range = 3.0  # the ICP clouds change: a new verdict cache too
    assert pipeline.verification_hash(clouds) != pipeline.verification_hash(RegisterConfig())


def test_walkthrough_name_is_taken_as_typed(registered, capsys):
    """--walkthrough 2026-11-02 is a video name, not a YAML date."""
    from a2s_slam.cli import register_main

    ws, _ = registered
    with pytest.raises(SystemExit) as exit:
        register_main(["--workspace", str(ws.path), "--walkthrough", "2026-11-02"])
    assert exit.value.code == 2
    assert "walkthrough '2026-11-02' is not an ingested video" in capsys.readouterr().err.replace("\n", "")


def test_depth_consistency_prefers_the_true_poses(sevenscenes_slice, tmp_path):
    """Without a reference: frame pairs agree better under the 7-Scenes poses than under the same poses
    with one frame moved by 5 cm."""
    from a2s_slam.evaluate import depth_consistency, overlapping_pairs

    ws = Workspace(tmp_path / "ws", create=True)
    ingest(ws, open_capture(sevenscenes_slice), "kitchen", IngestConfig(fps=0))
    true = {"kitchen": ws.video("kitchen").poses("reference")}
    pairs = overlapping_pairs(ws, [true], 6, seed=1)
    assert len(pairs) == 6 and all(abs(ka - kb) >= 10 for _, ka, _, kb in pairs)
    moved = {"kitchen": true["kitchen"].copy()}
    for _, _, _, kb in pairs:
        moved["kitchen"][kb, :3, 3] += [0.05, 0.0, 0.0]
    good, bad = depth_consistency(ws, true, pairs), depth_consistency(ws, moved, pairs)
    assert good["pairs"] == bad["pairs"] == 6
    assert good["fitness"] > 0.7 and bad["fitness"] < good["fitness"] - 0.1  # 0.82 and 0.60 when written


def test_featuremetric_switch_adds_one_edge_per_icp_loop(registered, tmp_path, monkeypatch):
    import a2s_slam.pipeline as pipeline

    batch_ws, batch = registered
    shutil.copytree(batch_ws.path, tmp_path / "ws")
    ws = Workspace(tmp_path / "ws")
    monkeypatch.setattr(pipeline, "verify", lambda *a, **k: pytest.fail("a pair was verified again"))
    config = RegisterConfig(**WALK)
    config.featuremetric.enabled = True
    report = register(ws, config)
    icp_edges = len(batch["loops"]) - batch["edges"]["inconsistent_loops"]
    assert batch["edges"]["featuremetric"] == 0 and batch["featuremetric_edges"] == []
    # off: no such edge; on: one beside every ICP loop edge that converged (here all of them)
    assert report["edges"]["featuremetric"] == len(report["featuremetric_edges"]) == icp_edges > 0
    assert report["edges"]["accepted_featuremetric"] > 0
    g2o = (ws.path / "registration" / "graph.g2o").read_text()
    assert g2o.count("kind=loop-featuremetric") == icp_edges
    assert report["videos"]["day2"]["state"] == "registered" and report["videos"]["office"]["state"] == "unregistered"
    # run again: every keyframe's dense map and every refinement come from the workspace's cache
    monkeypatch.setattr(pipeline, "dense_features", lambda *a, **k: pytest.fail("a dense map was computed again"))
    monkeypatch.setattr(pipeline, "refine", lambda *a, **k: pytest.fail("a pair was refined again"))
    again = register(ws, config)
    assert again["featuremetric_edges"] == report["featuremetric_edges"]
    import subprocess

    from a2s_slam.viz import record_registration, view_command
    rrd = record_registration(ws, ws.path / "recordings" / "registration.rrd")  # the new edges apart, in blue
    printed = subprocess.run([view_command(rrd, web=False)[0], "rrd", "print", str(rrd)], capture_output=True,
                             text=True).stdout
    assert "scene/graph/featuremetric" in printed and "scene/graph/loop" in printed


def test_localizer_switch_adds_one_prior_per_seeded_keyframe(registered, tmp_path, monkeypatch):
    """On: the localizer is trained on the walkthrough (then cached), every keyframe of a video in the
    graph that it found a pose for gets a robust prior, and the office (another room) stays
    unregistered whatever the localizer says about it."""
    import a2s_slam.seeding as seeding

    batch_ws, batch = registered
    shutil.copytree(batch_ws.path, tmp_path / "ws")
    ws = Workspace(tmp_path / "ws")
    config = RegisterConfig(**WALK)
    # the pose-regression head always answers (the coordinates head may find too few PnP inliers on
    # a localizer this small), so every keyframe of day2 is seeded
    config.localizer = config.localizer.model_copy(update={"enabled": True, "model": "absolute", "width": 128,
                                                           "renders": 150, "calibration_renders": 20, "epochs": 8})
    report = register(ws, config)
    assert batch["localizer"] == {"enabled": False}
    loc = report["localizer"]
    in_graph = [n for n in ("day2", "office") if report["videos"][n]["state"] == "registered"]
    assert in_graph == ["day2"] and report["videos"]["office"]["state"] == "unregistered"
    assert loc["priors"] == sum(loc["videos"][n]["seeded"] for n in in_graph) > 0
    assert loc["videos"]["day2"]["seeded"] == loc["videos"]["day2"]["keyframes"]
    g2o = (ws.path / "registration" / "graph.g2o").read_text()
    assert g2o.count("kind=localizer") == loc["priors"]
    monkeypatch.setattr(seeding, "train_localizer", lambda *a, **k: pytest.fail("the localizer was trained again"))
    again = register(ws, config)
    assert again["localizer"]["priors"] == loc["priors"]
    assert loc["videos"]["day2"]["fitted_to_depth"] == 0  # the absolute head reads images only
    # use_depth only chooses how a trained localizer solves for poses: switching it reuses the cache
    config.localizer = config.localizer.model_copy(update={"use_depth": False})
    assert register(ws, config)["localizer"]["priors"] == loc["priors"]
