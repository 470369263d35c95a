"""What a2s-register tells and keeps, on hand-made tracks: the reason it gives for a video it leaves
unregistered (what a user acts on) and the verdicts it keeps through an interrupt."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np

from a2s_slam import pipeline, registration_store
from a2s_slam.capture.workspace import Workspace
from a2s_slam.loops import LoopConfig, Verification
from a2s_slam.pipeline import KEY_STRIDE, Placement, RegisterConfig, initial_placement, verify_pairs, video_states
from a2s_slam.registration_store import CACHE
from a2s_slam.seeding import Seeds


def _track(name: str, number: int, n: int = 2) -> SimpleNamespace:
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = np.arange(n) * 0.2
    return SimpleNamespace(name=name, number=number, odometry=SimpleNamespace(T_odom_cam=T, keyframes=np.arange(n)),
                           keyframes=[SimpleNamespace(key=number * KEY_STRIDE + i, index=i) for i in range(n)])


def _versioned_pair(tmp_path, n: int):
    """Two videos of ``n`` keyframes with versions, by graph key, and an empty workspace."""
    A, B = _track("A", 0, n), _track("B", 1, n)
    A.version, B.version = "a" * 64, "b" * 64
    return {kf.key: (t, kf) for t in (A, B) for kf in t.keyframes}, Workspace(tmp_path / "ws", create=True)


def _loop(a: int, b: int) -> Verification:
    return Verification(a, b, True, "", np.eye(4), np.eye(6))


def test_a_video_joined_only_to_an_unplaced_one_is_told_so_not_that_its_loops_were_rejected():
    """B's loops with the walkthrough A are rejected by the graph, C's only loops (with B) are accepted:
    C's loops were not rejected, they lead to a piece that does not reach the walkthrough."""
    A, B, C = _track("A", 0), _track("B", 1), _track("C", 2)
    k = KEY_STRIDE
    checks = [_loop(0, k), _loop(1, k + 1), _loop(k, 2 * k), _loop(k + 1, 2 * k + 1)]
    edge_ids = dict(zip((10, 11, 12, 13), checks))
    result = SimpleNamespace(components=[{0, 1}, {k, k + 1, 2 * k, 2 * k + 1}],
                             inlier={10: False, 11: False, 12: True, 13: True})
    states = video_states([A, B, C], checks, Placement({}, set(), {}), result, edge_ids, Seeds())
    assert states["A"]["state"] == "registered"
    assert states["B"]["state"] == states["C"]["state"] == "unregistered"
    assert states["B"]["reason"] == ("of its 4 verified loops, 2 rejected as outliers by the pose graph, and its "
                                     "2 accepted loops join it only to videos not connected to the walkthrough (C)")
    assert "rejected" not in states["C"]["reason"] and "not connected to the walkthrough (B)" in states["C"]["reason"]
    assert states["C"]["accepted_loops"] == 2 and states["C"]["rejected_loops"] == 0


def test_loops_the_placement_left_out_are_not_blamed_on_the_pose_graph():
    """As above, but one of B's loops with A disagreed with B's placement and never entered the graph."""
    A, B, C = _track("A", 0), _track("B", 1), _track("C", 2)
    k = KEY_STRIDE
    checks = [_loop(0, k), _loop(1, k + 1), _loop(k, 2 * k), _loop(k + 1, 2 * k + 1)]
    edge_ids = {10: checks[0], 12: checks[2], 13: checks[3]}
    result = SimpleNamespace(components=[{0, 1}, {k, k + 1, 2 * k, 2 * k + 1}], inlier={10: False, 12: True, 13: True})
    states = video_states([A, B, C], checks, Placement({}, {1}, {}), result, edge_ids, Seeds())
    assert states["B"]["reason"].startswith("of its 4 verified loops, 1 rejected as outliers by the pose graph and "
                                            "1 disagreeing with a video's placement, and its 2 accepted loops")
    assert states["B"]["rejected_loops"] == 2


def test_one_verified_loop_is_too_few_to_place_a_video_not_a_disagreement():
    A, B = _track("A", 0, 3), _track("B", 1, 3)
    placement = initial_placement([A, B], [_loop(0, KEY_STRIDE)], LoopConfig(min_placement_support=2))
    assert "B" not in {t for t in ("A", "B") if KEY_STRIDE in placement.T_world}
    assert placement.notes["B"].startswith("only 1 verified loop(s)") and "disagree" not in placement.notes["B"]


def test_agreeing_loops_from_one_viewpoint_do_not_place_a_video_two_viewpoints_do():
    """A's keyframes 0 and 1 both see B's keyframe 0 (one view of B, as a look-alike room can match it):
    B stays unplaced and is told why. Loops to B's keyframes 0 and 2 (0.4 m apart on B's track) place
    it, and so does one view where a single loop may place a video."""
    A, B = _track("A", 0, 3), _track("B", 1, 3)
    k = KEY_STRIDE
    one_view = [_loop(0, k), Verification(1, k, True, "", np.linalg.inv(A.odometry.T_odom_cam[1]), np.eye(6))]
    placement = initial_placement([A, B], one_view, LoopConfig())
    assert k not in placement.T_world
    assert placement.notes["B"] == ("its 2 agreeing loops all see it from one viewpoint (within 0.00 m and 0 deg; "
                                    "0.3 m or 30 deg needed): one view can match a look-alike room")
    two_views = [_loop(0, k), Verification(2, k + 2, True, "", np.eye(4), np.eye(6))]
    assert k in initial_placement([A, B], two_views, LoopConfig()).T_world
    assert k in initial_placement([A, B], one_view, LoopConfig(placement_baseline_m=0.0)).T_world
    assert k in initial_placement([A, B], one_view[:1], LoopConfig(min_placement_support=1)).T_world


def test_verdicts_reached_before_an_interrupt_are_kept(tmp_path, monkeypatch):
    """Ctrl-C during verification keeps every verdict reached (they were saved only once a minute)."""
    calls = []

    def verify(ka, kb, config, T_seed=None):
        if len(calls) == 3:
            raise KeyboardInterrupt
        calls.append((ka.index, kb.index))
        return Verification(ka.key, kb.key, False, "too few matches")
    monkeypatch.setattr(pipeline, "verify", verify)
    by_key, ws = _versioned_pair(tmp_path, 5)
    pairs = [(i, KEY_STRIDE + i, "retrieval") for i in range(5)]
    with ws.writing():
        try:
            verify_pairs(ws, pairs, by_key, RegisterConfig())
        except KeyboardInterrupt:
            pass
        [cache] = (ws.path / CACHE).glob("verified-*.json")
        assert len(json.loads(cache.read_text())) == 3
        calls.clear()  # the next session verifies only the two pairs left
        monkeypatch.setattr(pipeline, "verify", lambda ka, kb, config, T_seed=None: (
            calls.append((ka.index, kb.index)) or Verification(ka.key, kb.key, False, "too few matches")))
        assert len(verify_pairs(ws, pairs, by_key, RegisterConfig())) == 5 and calls == [(3, 3), (4, 4)]


def test_an_unreadable_cache_is_computed_again_with_a_warning(tmp_path, monkeypatch, caplog):
    """A truncated cache file (a full disk, a killed copy) is a miss that names the file, not a traceback."""
    monkeypatch.setattr(pipeline, "verify",
                        lambda ka, kb, config, T_seed=None: Verification(ka.key, kb.key, False, "x"))
    by_key, ws = _versioned_pair(tmp_path, 2)
    with ws.writing():
        verify_pairs(ws, [(0, KEY_STRIDE, "retrieval")], by_key, RegisterConfig())
        [cache] = (ws.path / CACHE).glob("verified-*.json")
        cache.write_text(cache.read_text()[:10])
        assert len(verify_pairs(ws, [(0, KEY_STRIDE, "retrieval")], by_key, RegisterConfig())) == 1
    assert str(cache) in caplog.text and "unreadable cache" in caplog.text
    assert len(json.loads(cache.read_text())) == 1  # rewritten whole


def test_another_versions_caches_are_not_read_and_are_reported(tmp_path, monkeypatch, caplog):
    """Verdicts cached by one version of the code are computed again by the next (its CACHE folder), and
    register's start names the old entries with their size, so that a user can delete them."""
    calls = []
    monkeypatch.setattr(pipeline, "verify", lambda ka, kb, config, T_seed=None: (
        calls.append(ka.index) or Verification(ka.key, kb.key, False, "x")))
    by_key, ws = _versioned_pair(tmp_path, 2)
    with ws.writing():
        verify_pairs(ws, [(0, KEY_STRIDE, "retrieval")], by_key, RegisterConfig())
        verify_pairs(ws, [(0, KEY_STRIDE, "retrieval")], by_key, RegisterConfig())
        assert calls == [0]  # the same version reads its cache
        (ws.path / "registration" / "cache" / "stray-0.1.0-file.npz").write_bytes(b"x" * 2048)
        monkeypatch.setattr(pipeline, "CACHE", "registration/cache/9.9.9")  # as after a version bump
        verify_pairs(ws, [(0, KEY_STRIDE, "retrieval")], by_key, RegisterConfig())
        assert calls == [0, 0]
    monkeypatch.setattr(registration_store, "CACHE", "registration/cache/9.9.9")
    caplog.set_level("INFO")
    old = registration_store.other_versions_caches(ws)
    assert [p.name for p in old] == [CACHE.split("/")[-1], "stray-0.1.0-file.npz"]
    assert "2 entries" in caplog.text and "delete them" in caplog.text


def test_a_featuremetric_refinement_is_cached_under_the_pose_it_started_from(tmp_path, monkeypatch):
    """A seeded pair's ICP pose changes with the localizer's seed: its refinement must not be reused."""
    starts = []

    def refine(fi, fj, depth_i, K_i, K_j, T_ij, config, K_depth_i=None):
        starts.append(T_ij[0, 3])
        return SimpleNamespace(converged=True, inliers=50, T_ij=T_ij, information=np.eye(6), iterations=3)
    monkeypatch.setattr(pipeline, "refine", refine)
    A, B = _track("A", 0, 1), _track("B", 1, 1)
    A.version, B.version = "a" * 64, "b" * 64
    for t in (A, B):
        for kf in t.keyframes:
            kf.dense = kf.depth = kf.K_rgb = kf.K_depth = None
    by_key = {kf.key: (t, kf) for t in (A, B) for kf in t.keyframes}
    config = RegisterConfig.model_validate({"featuremetric": {"enabled": True}})
    ws = Workspace(tmp_path / "ws", create=True)
    with ws.writing():
        for x in (0.1, 0.1, 0.3):  # the same start twice (cached), then another
            T = np.eye(4)
            T[0, 3] = x
            pipeline.featuremetric_edges(ws, [Verification(0, KEY_STRIDE, True, "", T, np.eye(6))], by_key, config)
    assert starts == [0.1, 0.3]
