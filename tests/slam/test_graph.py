"""The GTSAM pose graph: accuracy on a synthetic loop, false-loop rejection, g2o conventions,
components, priors, incremental = batch, and non-keyframes following their keyframes."""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np
import pytest
from support import odometry_chain

from a2s_slam.geometry import pose_difference, pose_from_quat_trans
from a2s_slam.graph import (
    Edge,
    GraphConfig,
    PoseGraph,
    between_keyframes,
    chi2_quantile,
    info_from_g2o,
    info_to_g2o,
)

G2O = Path(__file__).resolve().parents[3] / "shared" / "data" / "posegraph-g2o"
SIG_R, SIG_T = 0.01, 0.02  # odometry and loop noise (rad, m)
INFO = np.diag([1 / SIG_R**2] * 3 + [1 / SIG_T**2] * 3)
N = 40
LOOPS = [(0, 39), (0, 20), (5, 25), (10, 30), (15, 35), (2, 38)]


def truth() -> dict[int, np.ndarray]:
    """N poses on a 5 m circle, facing along it, with a gentle height wave."""
    out = {}
    for k in range(N):
        a = 2 * np.pi * k / N
        out[k] = gtsam.Pose3(gtsam.Rot3.Rz(a + np.pi / 2), gtsam.Point3(5 * np.cos(a), 5 * np.sin(a),
                                                                       0.3 * np.sin(3 * a))).matrix()
    return out


def noisy(T: np.ndarray, rng) -> np.ndarray:
    xi = np.r_[rng.normal(0, SIG_R, 3), rng.normal(0, SIG_T, 3)]
    return T @ gtsam.Pose3.Expmap(xi).matrix()


def rel(a, b):
    return np.linalg.inv(a) @ b


def synthetic(config: GraphConfig | None = None, seed: int = 0, loops=LOOPS) -> tuple[PoseGraph, dict]:
    rng = np.random.default_rng(seed)
    gt = truth()
    g = PoseGraph(config)
    odometry_chain(g, gt[0], [noisy(rel(gt[k], gt[k + 1]), rng) for k in range(N - 1)], INFO)
    for i, j in loops:
        g.add_edge(Edge(i, j, noisy(rel(gt[i], gt[j]), rng), INFO, kind="loop", robust=True))
    g.anchor(0)
    return g, gt


def max_error(poses, ref) -> tuple[float, float]:
    rot = max(np.arccos(np.clip((np.trace(poses[k][:3, :3].T @ ref[k][:3, :3]) - 1) / 2, -1, 1)) for k in ref)
    return float(rot), float(max(np.linalg.norm(poses[k][:3, 3] - ref[k][:3, 3]) for k in ref))


def test_recovers_ground_truth():
    g, gt = synthetic()
    drift = max_error(g.initial, gt)
    res = g.optimize()
    rot, trans = max_error(res.poses, gt)
    # 39 odometry steps of 1 cm / 0.6 deg drift by ~0.3 m; the loops pull it back within 15 cm, 3.5 deg (estimation
    # noise: plain LM is the same).
    assert drift[1] > 0.2 and trans < 0.15 and rot < np.radians(3.5)
    assert res.rejected == [] and len(res.components) == 1 and res.cost_final < res.cost_initial
    assert res.gauge_keys == []  # anchor(0) holds the gauge


@pytest.mark.parametrize("loss", ["tls", "gm"])
def test_false_loop_is_flagged_and_ignored(loss):
    clean = synthetic()[0].optimize()
    g, _ = synthetic(GraphConfig(loss=loss))
    wrong = pose_from_quat_trans([0.5, -0.3, 0.7, 0.4], [4.0, -7.0, 2.0])  # ~2.2 rad off, metres off
    bad = g.add_edge(Edge(8, 28, wrong, INFO, kind="loop", robust=True))
    res = g.optimize()
    assert res.rejected == [bad] and res.weights[bad] < 0.5 and not res.inlier[bad]
    rot, trans = max_error(res.poses, clean.poses)
    assert trans < 1e-3 and rot < 1e-4
    # Without GNC the robust LM still reports it (its error is far above the chi-square bound).
    assert bad in g.optimize(gnc=False).rejected


def test_chi2_quantile():
    assert chi2_quantile(0.99, 6) == pytest.approx(16.8119, abs=1e-3)
    assert chi2_quantile(0.5, 6) == pytest.approx(5.3481, abs=1e-3)


def test_information_order_g2o_vs_gtsam():
    # g2o: (x y z | rx ry rz); diag 1..6 -> GTSAM (rotation first) diag 4 5 6 1 2 3.
    upper = np.zeros(21)
    upper[[0, 6, 11, 15, 18, 20]] = [1, 2, 3, 4, 5, 6]
    assert np.allclose(np.diag(info_from_g2o(upper)), [4, 5, 6, 1, 2, 3])
    # A full (correlated) information survives the round trip.
    A = np.random.default_rng(1).normal(size=(6, 6))
    info = A @ A.T + 6 * np.eye(6)
    assert np.allclose(info_from_g2o(info_to_g2o(info)), info)


def test_g2o_round_trip_and_gtsam_reader(tmp_path):
    g, _ = synthetic()
    A = np.random.default_rng(2).normal(size=(6, 6))
    full = A @ A.T + 6 * np.eye(6)
    g.add_edge(Edge(3, 33, rel(g.initial[3], g.initial[33]), full, kind="icp", robust=True))
    g.add_prior(7, g.initial[7], INFO, robust=True, kind="localizer")
    text = g.to_g2o()
    back = PoseGraph.from_g2o(text)
    assert sorted(back.initial) == sorted(g.initial) and len(back.edges) == len(g.edges)
    for e, f in zip(g.edges.values(), back.edges.values()):
        assert (e.i, e.j, e.kind, e.robust) == (f.i, f.j, f.kind, f.robust)
        assert np.allclose(e.T_ij, f.T_ij, atol=1e-12) and np.allclose(e.information, f.information)
    assert [(p.key, p.kind, p.robust) for p in back.priors.values()] == [(0, "anchor", False), (7, "localizer", True)]
    assert all(np.allclose(p.information, q.information) for p, q in zip(g.priors.values(), back.priors.values()))
    # gtsam's own reader sees the same edges, measurements and information (it skips the priors).
    path = tmp_path / "graph.g2o"
    g.write_g2o(path)
    factors, values = gtsam.readG2o(str(path), True)
    between = [factors.at(n) for n in range(factors.size()) if isinstance(factors.at(n), gtsam.BetweenFactorPose3)]
    assert values.size() == len(g.initial) and len(between) == len(g.edges)
    for e, f in zip(g.edges.values(), between):
        assert f.keys() == [e.i, e.j]
        assert np.allclose(f.measured().matrix(), e.T_ij, atol=1e-9)
        R = f.noiseModel().R()
        assert np.allclose(R.T @ R, e.information, rtol=1e-6)


def test_disconnected_components_are_reported():
    g = PoseGraph()
    step = pose_from_quat_trans([0, 0, 0, 1], [1, 0, 0])
    for base in (0, 100):
        T = np.eye(4)
        for k in range(base, base + 10):
            g.add_pose(k, T)
            if k > base:
                g.add_edge(Edge(k - 1, k, step, INFO, kind="odometry", robust=False))
            T = T @ step
    g.anchor(0)
    res = g.optimize()
    assert [sorted(c) for c in res.components] == [list(range(10)), list(range(100, 110))]
    assert res.gauge_keys == [100]  # the second component is held at its initial pose, and says so
    assert np.allclose(res.poses[105], g.initial[105], atol=1e-9)


def test_priors_pull_a_node_and_wrong_robust_priors_are_rejected():
    g, gt = synthetic(loops=[])
    target = gt[N - 1]  # the odometry end has drifted; a localizer fix puts it back
    before = np.linalg.norm(g.initial[N - 1][:3, 3] - target[:3, 3])
    g.add_prior(N - 1, target, np.diag([1e4] * 3 + [1e4] * 3), robust=False)
    res = g.optimize()
    after = np.linalg.norm(res.poses[N - 1][:3, 3] - target[:3, 3])
    assert before > 0.1 and after < 0.01
    # A robust localizer prior 10 m off is rejected by GNC; a good one is kept.
    g2, gt2 = synthetic()
    good = g2.add_prior(20, gt2[20], INFO, robust=True)
    bad = g2.add_prior(30, gt2[30] @ pose_from_quat_trans([0, 0, 0, 1], [10, 0, 0]), INFO, robust=True)
    res2 = g2.optimize()
    assert res2.inlier[good] and not res2.inlier[bad]


def test_incremental_and_warm_start_equal_batch():
    # Same kernel width in both (with estimate_scale iSAM2 fixes it from the first session only).
    config = GraphConfig(gnc=False, estimate_scale=False)
    batch_graph, _ = synthetic(config)
    batch = batch_graph.optimize()
    # Two sessions: poses 0-24 with their edges, then the rest (an iSAM2 update each time).
    full, _ = synthetic(config)
    inc = PoseGraph(config)
    for session_end in (24, N - 1):
        for k in range(session_end + 1):
            if k not in inc.initial:
                inc.add_pose(k, full.initial[k])
        for e in list(full.edges.values()):
            if max(e.i, e.j) <= session_end and all((f.i, f.j) != (e.i, e.j) for f in inc.edges.values()):
                inc.add_edge(e)
        if session_end == 24:
            inc.anchor(0)
        res = inc.update()
    rot, trans = max_error(res.poses, batch.poses)
    assert trans < 1e-3 and rot < 1e-4  # iSAM2 relinearises above 1e-3; batch LM stops at 1e-5 relative
    # Warm start from the batch result: same answer, in fewer iterations.
    warm = batch_graph.optimize(initial=batch.poses)
    rot, trans = max_error(warm.poses, batch.poses)
    assert trans < 1e-4 and rot < 1e-5 and warm.iterations < batch.iterations  # LM stops at 1e-5 relative


def test_incremental_unpins_a_component_that_joins_the_anchored_one():
    """iSAM2 pins a component that nothing holds at its initial pose; when a later session's edge joins
    it to the anchored map, the pin goes (it stayed, and fought the anchor: the joined pose sat
    between the two), so the result equals batch."""
    config = GraphConfig(gnc=False, estimate_scale=False)
    step = np.eye(4)
    step[0, 3] = 1.0
    info = np.eye(6) * 1e4
    poses = {k: np.linalg.matrix_power(step, k) for k in range(3)}
    poses |= {10: step @ step @ step, 11: np.linalg.matrix_power(step, 4)}
    start = {**poses, 10: poses[10] @ pose_from_quat_trans([0, 0, 0, 1], [0.0, 0.5, 0.0])}  # 0.5 m off
    start[11] = start[10] @ step
    edges = [Edge(0, 1, step, info, "odometry", False), Edge(1, 2, step, info, "odometry", False),
             Edge(10, 11, step, info, "odometry", False)]
    bridge = Edge(2, 10, step, info, "loop", False)

    def graph(with_bridge: bool) -> PoseGraph:
        g = PoseGraph(config)
        for k, T in start.items():
            g.add_pose(k, T)
        for e in edges + [bridge] * with_bridge:
            g.add_edge(e)
        g.anchor(0)
        return g

    inc = graph(False)
    assert inc.update().gauge_keys == [10]  # the second piece, pinned where it starts
    inc.add_edge(bridge)
    res = inc.update()
    assert res.gauge_keys == []
    batch = graph(True).optimize()
    rot, trans = max_error(res.poses, batch.poses)
    assert trans < 1e-4 and rot < 1e-5
    assert np.linalg.norm(res.poses[10][:3, 3] - poses[10][:3, 3]) < 1e-3  # where the bridge puts it


def _slice(name: str, n: int) -> str:
    """The first ``n`` vertices of a real g2o graph and the edges among them."""
    path = G2O / f"{name}.g2o"
    if not path.exists():
        pytest.skip(f"real data not found at {path} (the shared data folder sits beside the repository)")
    keep = []
    for line in path.read_text().splitlines():
        t = line.split()
        if t and ((t[0].startswith("VERTEX") and int(t[1]) < n) or
                  (t[0].startswith("EDGE") and int(t[1]) < n and int(t[2]) < n)):
            keep.append(line)
    return "\n".join(keep) + "\n"


def test_real_slice_reads_like_gtsam():
    text = _slice("sphere_bignoise_vertex3", 200)
    g = PoseGraph.from_g2o(text)
    factors, values = gtsam.readG2o(str(_write(text)), True)
    assert factors.size() == len(g.edges) and values.size() == len(g.initial) == 200
    assert sum(e.robust for e in g.edges.values()) == sum(e.j != e.i + 1 for e in g.edges.values()) > 0
    f, e = factors.at(10), g.edges[10]
    assert np.allclose(f.measured().matrix(), e.T_ij, atol=1e-9)
    assert np.allclose(f.noiseModel().R().T @ f.noiseModel().R(), e.information, rtol=1e-6)


def test_real_slice_garage_false_loops():
    text = _slice("parking-garage", 500)
    clean = PoseGraph.from_g2o(text, GraphConfig(gnc=False, robust_kernel="none"))
    ref = clean.optimize()
    g = PoseGraph.from_g2o(text)
    rng = np.random.default_rng(0)
    loop_info = next(e.information for e in g.edges.values() if e.robust)
    false = []
    for i, j in [(3, 450), (40, 320), (77, 490), (10, 299), (460, 20), (200, 100)]:
        q = rng.normal(size=4)
        T = pose_from_quat_trans(q / np.linalg.norm(q), rng.uniform(-50, 50, 3))
        false.append(g.add_edge(Edge(i, j, T, loop_info, kind="false", robust=True)))
    res = g.optimize()
    assert set(false) <= set(res.rejected) and len(res.rejected) <= len(false) + 2
    ids = sorted(clean.edges)
    assert g.cost(res.poses, ids) <= 1.01 * clean.cost(ref.poses, ids)


def _write(text: str) -> Path:
    import tempfile
    f = tempfile.NamedTemporaryFile("w", suffix=".g2o", delete=False)
    f.write(text)
    f.close()
    return Path(f.name)


def test_frames_between_keyframes_share_the_correction_of_the_odometry_in_proportion():
    # Odometry: a straight line along x at 0.1 m a frame, frames 0, 4 and 8 are keyframes.
    odom = np.stack([pose_from_quat_trans([0, 0, 0, 1], [0.1 * n, 0, 0]) for n in range(10)])
    keyframes = [0, 4, 8]
    # The graph: the whole video 2 m up and turned 30 degrees about z, and frame 4 a further 0.08 m and
    # 10 degrees on (the odometry's drift between keyframes 0 and 4), keyframe 8 kept that far on.
    moved = pose_from_quat_trans([0, 0, np.sin(np.pi / 12), np.cos(np.pi / 12)], [0, 0, 2])
    drift = pose_from_quat_trans([0, 0, np.sin(np.pi / 36), np.cos(np.pi / 36)], [0.08, 0, 0])
    new = np.stack([moved @ odom[0], moved @ odom[0] @ drift @ odom[4], moved @ odom[0] @ drift @ odom[8]])
    out = between_keyframes(odom, keyframes, new)
    np.testing.assert_allclose(out[keyframes], new, atol=1e-12)  # keyframes keep the graph's poses
    # between 4 and 8 the correction is the same at both ends: every frame moves rigidly with both
    for n in (5, 6, 7, 9):  # 9: after the last keyframe, rigid with it
        np.testing.assert_allclose(np.linalg.inv(new[1]) @ out[n], np.linalg.inv(odom[4]) @ odom[n], atol=1e-12)
    # frame 2, halfway from 0 to 4, gets half the drift (Exp(Log(drift) / 2), here 5 degrees)
    F = np.linalg.inv(new[0]) @ new[1] @ np.linalg.inv(np.linalg.inv(odom[0]) @ odom[4])
    np.testing.assert_allclose(F, drift, atol=1e-12)
    half = gtsam.Pose3.Expmap(0.5 * gtsam.Pose3.Logmap(gtsam.Pose3(drift))).matrix()
    np.testing.assert_allclose(out[2], new[0] @ half @ odom[2], atol=1e-12)
    assert pose_difference(new[0], out[2])[1] == pytest.approx(5.0)
    # the nearest keyframe's rigid move would put frame 2 a full drift (10 degrees) or none away
    assert not np.allclose(out[2], new[0] @ odom[2])
    assert not np.allclose(out[2], new[1] @ np.linalg.inv(odom[4]) @ odom[2])


def test_g2o_odometry_is_the_chain_of_consecutive_vertices_with_its_gaps_bridged():
    g = PoseGraph()
    for k in range(6):
        g.add_pose(k, np.eye(4))
    for i, j in [(0, 1), (2, 1), (1, 3), (0, 4), (3, 4), (4, 5)]:  # no edge joins 2 and 3
        g.add_edge(Edge(i, j, np.eye(4), INFO))
    text = "\n".join(line for line in g.to_g2o().splitlines() if not line.startswith("# a2s"))
    back = PoseGraph.from_g2o(text)
    odometry = {(e.i, e.j) for e in back.edges.values() if not e.robust and e.kind == "odometry"}
    # 2 -> 1 is consecutive the other way round; 1 -> 3 is the shortest edge over the gap; 0 -> 4 a loop
    assert odometry == {(0, 1), (2, 1), (1, 3), (3, 4), (4, 5)}


def test_real_slice_cubicle_known_inliers_span_every_gap():
    text = _slice("cubicle", 400)
    g = PoseGraph.from_g2o(text)
    known = [(min(e.i, e.j), max(e.i, e.j)) for e in g.edges.values() if not e.robust]
    consecutive = {lo for lo, hi in known if hi == lo + 1}
    assert len(consecutive) < 399  # the file's own chain has gaps (19, 24, 27, ...)
    assert all(any(lo <= k < hi for lo, hi in known) for k in range(399))
    assert sum(hi - lo > 1 for lo, hi in known) == 399 - len(consecutive)  # one bridge a gap here


def test_cubicle_cross_terms_move_to_where_a_planar_graph_has_them():
    """bench_graph.planar_cross_terms: cubicle's indefinite informations (off-diagonals at (z, qx),
    (z, qy), g2o order) become positive definite with them at (x, yaw), (y, yaw); valid ones stay."""
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
    from bench_graph import planar_cross_terms

    text = _slice("cubicle", 300)
    fixed, moved = planar_cross_terms(text)
    before, after = PoseGraph.from_g2o(text), PoseGraph.from_g2o(fixed)
    assert moved == len(before.repaired) > 0 and after.repaired == []
    assert planar_cross_terms(fixed) == (fixed, 0)  # nothing left to move
    edge = next(i for i in before.repaired)
    info = after.edges[edge].information  # GTSAM order: rotation (yaw at 2), then translation (x, y at 3, 4)
    assert info[2, 3] != 0 and info[2, 4] != 0 and np.linalg.eigvalsh(info).min() > 0
    assert planar_cross_terms(_slice("parking-garage", 200))[1] == 0
