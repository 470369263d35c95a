"""Pairwise loop consistency and the seeded GNC it feeds: which loops a neighbour vouches for, GNC
with 30 % false loops on a two-lap synthetic graph, invalid (indefinite) information matrices."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from support import odometry_chain

from a2s_slam.geometry import pose_from_quat_trans
from a2s_slam.graph import Edge, GraphConfig, PoseGraph, psd_information
from a2s_slam.loop_consistency import (
    _relative_covariance,
    loop_support,
    odometry_chains,
)

N = 80  # two laps of 40 poses round a 5 m circle: pose k and k + 40 are the same place
SIG_R, SIG_T = 0.005, 0.01
INFO = np.diag([1 / SIG_R**2] * 3 + [1 / SIG_T**2] * 3)


def place(k: int) -> np.ndarray:
    a = 2 * np.pi * (k % 40) / 40
    return gtsam.Pose3(gtsam.Rot3.Rz(a + np.pi / 2), gtsam.Point3(5 * np.cos(a), 5 * np.sin(a), 0.0)).matrix()


def two_laps(false_fraction: float = 0.0, seed: int = 0, config: GraphConfig | None = None):
    """Odometry along both laps, a true loop from every pose of the second lap to the first, and
    round(fraction * loops) false loops between random poses (random rotation, metres off)."""
    rng = np.random.default_rng(seed)

    def noisy(T):
        return T @ gtsam.Pose3.Expmap(np.r_[rng.normal(0, SIG_R, 3), rng.normal(0, SIG_T, 3)]).matrix()

    g = PoseGraph(config)
    odometry_chain(g, place(0), [noisy(np.linalg.inv(place(k)) @ place(k + 1)) for k in range(N - 1)], INFO)
    true = [g.add_edge(Edge(k, k + 40, noisy(np.linalg.inv(place(k)) @ place(k + 40)), INFO)) for k in range(40)]
    false = []
    for _ in range(round(false_fraction * len(true))):
        i, j = sorted(rng.choice(N, 2, replace=False))
        if j - i < 2:
            continue
        q = rng.normal(size=4)
        wrong = pose_from_quat_trans(q / np.linalg.norm(q), rng.uniform(-5, 5, 3))
        false.append(g.add_edge(Edge(int(i), int(j), wrong, INFO, kind="false")))
    g.anchor(0)
    return g, true, false


def support_inputs(g: PoseGraph) -> tuple[list, list]:
    """loop_support's odometry (i, j, T_ij, information) and loops (id, i, j, T_ij, information) of ``g``."""
    odometry = [(x.i, x.j, x.T_ij, x.information) for x in g.edges.values() if not x.robust]
    loops = [(i, x.i, x.j, x.T_ij, x.information) for i, x in g.edges.items() if x.robust]
    return odometry, loops


@pytest.mark.parametrize("z", [None, 2.326])  # the fixed multiple of the median; the log-normal bound
def test_neighbours_vouch_for_true_loops_only(z):
    g, true, false = two_laps(0.3, config=GraphConfig(consistency_z=z))
    support = g.loop_support()
    assert support.pairs >= 10 and support.median_d2 > 0
    assert set(true) <= support.supported  # every true loop has consistent neighbours (k +- 1, k +- 2)
    assert not support.supported & set(false)


def test_pair_errors_are_chi_square_under_the_composed_covariance():
    """Loops 10x tighter than the odometry between them (cubicle's two-step loops): weighted by the
    cycle's covariance, composed from both loops and both odometry stretches, a true pair's squared
    error is chi-square with 6 DoF (median 5.35); weighted by the loops' information alone (before 2026-12-18) the
    median came out about 240 times larger (1,267 on the first of these graphs)."""
    rng = np.random.default_rng(1)
    loop_sigma = np.r_[[SIG_R / 10] * 3, [SIG_T / 10] * 3]
    odo_sigma = np.r_[[SIG_R] * 3, [SIG_T] * 3]
    medians = []
    for _ in range(5):
        g = PoseGraph()
        steps = [np.linalg.inv(place(k)) @ place(k + 1) @ gtsam.Pose3.Expmap(rng.normal(0, odo_sigma)).matrix()
                 for k in range(N - 1)]
        odometry_chain(g, place(0), steps, np.diag(1 / odo_sigma**2))
        for k in range(40):
            Z = np.linalg.inv(place(k)) @ place(k + 40) @ gtsam.Pose3.Expmap(rng.normal(0, loop_sigma)).matrix()
            g.add_edge(Edge(k, k + 40, Z, np.diag(1 / loop_sigma**2)))
        medians.append(g.loop_support().median_d2)
    assert 4.0 < np.median(medians) < 7.0, medians


def test_relative_covariance_matches_sampled_odometry():
    """The odometry stretch's covariance (composed along the chain through the adjoints, either
    direction) against 4,000 sampled compositions of the same noisy edges."""
    rng = np.random.default_rng(2)
    sigma = np.r_[[0.02] * 3, [0.05] * 3]
    steps = [np.linalg.inv(place(k)) @ place(k + 1) for k in range(3)]
    odometry = [(k, k + 1, steps[k], np.diag(1 / sigma**2)) for k in range(3)]
    pose, _, step, parent = odometry_chains(range(4), odometry)
    for u, v in ((0, 3), (3, 1)):
        T_uv = np.linalg.inv(pose[u]) @ pose[v]
        samples = []
        for _ in range(4000):
            noisy = [s @ gtsam.Pose3.Expmap(rng.normal(0, sigma)).matrix() for s in steps]
            P = [np.eye(4)]
            for s in noisy:
                P.append(P[-1] @ s)
            samples.append(gtsam.Pose3.Logmap(gtsam.Pose3(np.linalg.inv(T_uv) @ np.linalg.inv(P[u]) @ P[v])))
        sampled = np.cov(np.array(samples).T)
        predicted = _relative_covariance(u, v, pose, step, parent)
        assert np.allclose(predicted, sampled, rtol=0.15, atol=0.1 * np.abs(predicted).max()), (u, v)


def test_too_few_pairs_support_nothing():
    g, _, _ = two_laps()
    odometry, loops = support_inputs(g)
    loops = loops[:3]  # 3 pairs
    assert loop_support(g.initial, odometry, loops).supported == set()


SEEDED = GraphConfig(consistency=True)


def test_seeded_gnc_rejects_30_percent_false_loops():
    clean, _, _ = two_laps(0.0)
    ref = clean.optimize()
    g, true, false = two_laps(0.3, config=SEEDED)
    res = g.optimize()
    assert len(res.supported) >= len(true) and set(res.rejected) == set(false)
    assert g.cost(res.poses, sorted(clean.edges)) <= 1.001 * clean.cost(ref.poses)
    assert len(two_laps(0.3)[0].optimize().supported) == 0  # off by default: the plain LM-then-GNC path


def test_supported_loops_get_the_wider_bound():
    """A true loop 10 sigma off in each translation axis that its neighbours still vouch for (under the
    fixed pair bound, 30x the median: the log-normal one is about 4x on these chi-square pairs): kept
    with the wider bound for supported loops, rejected with the plain bound (supported_threshold=1)."""
    for widen in (100.0, 1.0):
        g, true, _ = two_laps(config=GraphConfig(consistency=True, consistency_z=None, supported_threshold=widen))
        loop = next(i for i in true if g.edges[i].i == 20)
        e = g.edges[loop]
        g.edges[loop] = Edge(e.i, e.j, e.T_ij @ pose_from_quat_trans([0, 0, 0, 1], 10 * SIG_T * np.ones(3)),
                             e.information)
        assert g.loop_support().neighbours[loop] >= 2
        res = g.optimize()
        assert res.inlier[loop] is (widen > 1), widen
        assert all(res.inlier[i] for i in true if i != loop)


def test_one_huge_false_loop_does_not_stop_gnc_at_its_first_step():
    """A residual 1e6 x the bound sets GNC's first mu near 0, where every weight is near 0: that
    must not read as 'all weights binary, done' (it once rejected every loop of cubicle)."""
    g, true, _ = two_laps(config=SEEDED)
    huge = g.add_edge(Edge(3, 60, pose_from_quat_trans([0, 0, 0, 1], [4e3, 0, 0]), INFO, kind="false"))
    res = g.optimize()
    assert res.rejected == [huge] and all(res.inlier[i] for i in true)


def test_indefinite_information_is_repaired_and_reported():
    info = np.diag([100.0, 100, 10, 10, 1e4, 1e4])
    info[2, 3] = info[3, 2] = 50.0  # eigenvalues of that block: 60 and -40
    fixed, changed = psd_information(info)
    assert changed and np.all(np.linalg.eigvalsh(fixed) > 0)
    assert np.allclose(np.sort(np.linalg.eigvalsh(fixed)), np.sort(np.abs(np.linalg.eigvalsh(info))))
    same, unchanged = psd_information(INFO)
    assert not unchanged and np.array_equal(same, INFO)
    g = PoseGraph()
    g.add_pose(0, np.eye(4))
    g.add_pose(1, np.eye(4))
    bad = g.add_edge(Edge(0, 1, np.eye(4), info, kind="odometry", robust=False))
    assert g.repaired == [bad] and np.allclose(g.edges[bad].information, fixed)


def test_log_normal_pair_bound_follows_the_spread_of_pair_errors():
    """On chi-square pairs the log-normal bound (z = 2.326) is about 4x the median, so a true loop
    10 sigma off in each translation axis loses the support the fixed 30x bound gave it; with
    heavy-tailed loop noise (every fifth loop 10x noisier) the bound widens."""
    g, true, _ = two_laps()
    loop = next(i for i in true if g.edges[i].i == 20)
    e = g.edges[loop]
    g.edges[loop] = Edge(e.i, e.j, e.T_ij @ pose_from_quat_trans([0, 0, 0, 1], 10 * SIG_T * np.ones(3)), e.information)
    odometry, loops = support_inputs(g)
    assert loop in loop_support(g.initial, odometry, loops, k=30.0).supported
    chi2 = loop_support(g.initial, odometry, loops, z=2.326)
    assert loop not in chi2.supported and 2.5 < chi2.bound < 8
    rng = np.random.default_rng(3)
    heavy = [(i, a, b, T @ gtsam.Pose3.Expmap(rng.normal(0, 10 * SIG_T, 6)).matrix() if n % 5 == 0 else T, info)
             for n, (i, a, b, T, info) in enumerate(loops)]
    assert loop_support(g.initial, odometry, heavy, z=2.326).bound > 2 * chi2.bound


def test_a_loop_stored_backwards_is_tested_as_the_same_measurement():
    """Loop j -> i with the inverse pose and its information moved by the adjoint is the same
    measurement as i -> j: the pair errors, and so the support, must not change."""
    g, _, _ = two_laps(0.3)
    odometry, loops = support_inputs(g)
    backwards = []
    for n, (i, a, b, T, info) in enumerate(loops):
        if n % 2:
            A_inv = np.linalg.inv(gtsam.Pose3(T).AdjointMap())  # cov' = Ad(T) cov Ad(T)^T
            info = A_inv.T @ info @ A_inv
            a, b, T = b, a, np.linalg.inv(T)
        backwards.append((i, a, b, T, info))
    forward, reverse = loop_support(g.initial, odometry, loops), loop_support(g.initial, odometry, backwards)
    assert np.isclose(forward.median_d2, reverse.median_d2, rtol=1e-6) and forward.neighbours == reverse.neighbours
