"""Registration of a small synthetic world (walkthrough + 2 agent videos on two days, with the day's
lighting and furniture changes) against its exact ground truth."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from a2s_slam.capture import open_capture
from a2s_slam.capture.ingest import IngestConfig, ingest
from a2s_slam.capture.workspace import Workspace
from a2s_slam.evaluate import registration_errors
from a2s_slam.pipeline import RegisterConfig, register
from a2s_slam.registration_store import load_registration
from a2s_slam.synth.generate import generate
from a2s_slam.synth.presets import get_preset


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("synthetic")
    # the demo's resolution (XFeat needs it), a shorter walkthrough and two short agent videos
    generate(get_preset("demo", videos=2, frames=60, walkthrough_frames=150), tmp / "captures", seed=0)
    ws = Workspace(tmp / "ws", create=True)
    for folder in sorted(p for p in (tmp / "captures").iterdir() if p.is_dir()):
        ingest(ws, open_capture(folder), folder.name, IngestConfig())
    return ws, register(ws, RegisterConfig()), tmp / "captures"


def test_three_synthetic_videos_are_placed_within_bounds(synthetic):
    ws, report, captures = synthetic
    assert [v["state"] for v in report["videos"].values()] == ["registered"] * 3
    errors = registration_errors(ws, captures)
    assert errors["ate_rmse_m"] < 0.08, errors
    for name, v in errors["videos"].items():
        assert v["translation_m"] < 0.12 and v["rotation_deg"] < 2.0, (name, v)
    assert errors["up_tilt_deg"] < 1.0  # the floor found and made z = 0


def test_loops_that_disagree_with_a_placement_stay_out_of_the_graph(synthetic):
    """This world has repeated textures: some verified loops are wrong by up to 2 m. They are listed as
    rejected by the placement consensus, and none of them is an edge of the solved graph."""
    ws, report, _ = synthetic
    placement_rejected = [lp for lp in report["loops"] if lp["rejected_by"] == "placement"]
    assert report["edges"]["inconsistent_loops"] == len(placement_rejected) > 0
    assert all(not lp["accepted"] and lp["weight"] is None for lp in placement_rejected)
    graph_loops = [lp for lp in report["loops"] if lp["rejected_by"] != "placement"]
    g2o = (ws.path / "registration" / "graph.g2o").read_text()
    assert g2o.count("loop-icp") == len(graph_loops)
    regs = load_registration(ws)
    assert all(np.isfinite(r.T_world_cam).all() for r in regs.values())


def test_a_re_ingested_walkthrough_keeps_the_scene_frame_and_gets_new_caches(synthetic, tmp_path):
    """Re-ingested at another rate, the walkthrough is another version (its cached odometry and features
    are for other frames: reused, they crashed or misplaced it) and the last in ingest order; the next
    session still builds the scene frame from it, and its poses are for the frames stored now."""
    ws, _, _ = synthetic
    shutil.copytree(ws.path, tmp_path / "ws")
    copy = Workspace(tmp_path / "ws")
    walk = copy.videos()[0]
    source = copy.video_row(walk, "complete")["source"]
    ingest(copy, open_capture(source), walk, IngestConfig(fps=5))
    assert copy.videos()[-1] == walk  # a re-ingest moves it to the end
    report = register(copy, RegisterConfig())
    regs = load_registration(copy)
    assert regs[walk].walkthrough and report["videos"][walk]["confidence"] == 1.0
    assert len(regs[walk].T_world_cam) == len(copy.video(walk)) and regs[walk].version == copy.video(walk).version
    assert all(r.state == "registered" for r in regs.values()), {n: r.reason for n, r in regs.items()}
