"""The GTSAM pose graph: build it, insert values, optimise, read results.

Every factor is native (``BetweenFactorPose3``, ``PriorFactorPose3`` with Gaussian or robust noise
models); refinement that needs custom residuals (ICP, featuremetric) happens outside and comes in as
a relative pose with its information matrix. Keys are plain ints.

    graph = PoseGraph()
    graph.add_pose(0, T_world_0); graph.add_pose(1, T_world_1)
    graph.add_edge(Edge(0, 1, T_01, info, kind="odometry", robust=False))
    graph.anchor(0)
    result = graph.optimize()          # LM with robust loops, then GNC-TLS; odometry are known inliers
    result.poses[1], result.rejected   # optimised T_world_cam; robust edges/priors GNC switched off

Information matrices are 6x6 in GTSAM's Pose3 tangent order (rotation, then translation); g2o files
order translation first and are converted in ``to_g2o`` / ``from_g2o`` only. See docs/graph.md.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import gtsam
import numpy as np

from a2s_slam.config import StrictModel
from a2s_slam.geometry import pose_difference, pose_from_quat_trans, rot_to_quat
from a2s_slam.log import log
from a2s_slam.loop_consistency import LoopSupport, loop_support


class GraphConfig(StrictModel):
    """How the pose graph is optimised (defaults are what the benchmarks ran with)."""

    gnc: bool = True  # run GNC after the robust LM (False: robust LM only)
    loss: Literal["tls", "gm"] = "tls"  # GNC surrogate: truncated least squares or Geman-McClure
    # An edge is an inlier when its squared Mahalanobis error is below the chi-square quantile of
    # 6 DoF at this probability (0.99 -> 16.81, i.e. GTSAM error 0.5 * 16.81 = 8.4).
    inlier_chi2_prob: float = 0.99
    # Front ends (and the g2o benchmarks) often state covariances far looser than the residuals
    # really are; a threshold on the stated covariance then accepts false loops. With this on, the
    # chi-square threshold and the kernel width are multiplied by a robust scale s: the median
    # squared Mahalanobis error of the robust edges over the median of chi2_6 (5.35), corrected for
    # the graph's redundancy (see residual_scale). False: trust the stated covariances (s = 1).
    estimate_scale: bool = True
    # Options measured on the g2o benchmarks and left off by default (docs/graph.md, "What did not
    # work"): a floor under s (1: never reject what the stated covariances accept), s re-estimated at
    # every GNC step (fixes torus3D at 30 % false loops, breaks torus3D at 10 % and parking-garage),
    # and a second robust LM from the least-squares solution (keeps the lower robust cost).
    min_scale: float = 0.0
    gnc_rescale: bool = False
    robust_kernel: Literal["huber", "cauchy", "none"] = "cauchy"  # kernel on robust edges in the first LM
    robust_k: float = 4.1  # kernel width on the Mahalanobis norm (sqrt of chi2_6(0.99) = 4.1), times sqrt(s)
    least_squares_start: bool = False
    # Seeding from consistent loops (a2s_slam/loop_consistency.py): loops that a neighbouring loop
    # closes a consistent cycle with (pair error within the bound below,
    # neighbours within consistency_window odometry steps at both ends) set the start of GNC (a robust LM on
    # the odometry and them only) and the residual scale (their median); GNC still decides every
    # robust edge, these included. Used when at least 5 loops are supported. Off by default: on the
    # g2o benchmarks it meets goals the plain path misses, but on the 7-Scenes registration its
    # ATE was 4.3 cm against 3.8 cm (BENCHMARKS.md, "Robust back end").
    consistency: bool = False
    consistency_window: int = 2
    consistency_k: float = 30.0
    # The pair bound: the median pair error times exp(z * the robust (MAD) spread of the pairs' log
    # errors), a log-normal's quantile (2.326: its 99 %), so that it follows how heavy-tailed the
    # true pairs are; None: consistency_k times the median (the bound until 2026-12-18). On the g2o
    # benchmarks z = 2.326 meets the goal in 6 of 8 cases, k = 30 in 5 (docs/graph.md).
    consistency_z: float | None = 2.326
    # GNC's inlier bound for the supported loops may be wider than everyone else's (true loops are
    # heavier-tailed than chi-square; a consistent neighbour is independent evidence): up to this
    # factor, but never reaching into the errors of the unsupported loops (half their median at the
    # seeded solution; docs/graph.md). 1: the same bound for every loop.
    supported_threshold: float = 100.0
    widen_min_neighbours: int = 2  # the wider bound is for loops with at least this many consistent neighbours
    # The seeded start also runs from GTSAM's chordal initialisation (InitializePose3) of the same
    # edges and keeps the lower robust cost: LM from poor initial values stops in a poor minimum.
    chordal_start: bool = True
    reject_weight: float = 0.5  # robust edges whose final GNC weight is below this are rejected
    max_iterations: int = 100  # LM iterations (each solve, including each GNC inner solve)
    # GNC outer iterations. The superlinear schedule takes mu from 1e-6 to ~1 in 5 steps and to
    # ~1e3 (TLS proper) in ~20 more; with cut-short inner solves the weights rarely settle to
    # exactly 0/1, so without this cap GNC would run its full 100 iterations.
    gnc_max_iterations: int = 30
    gnc_cost_tol: float = 1e-4  # GNC stops (once mu >= 1) when its weighted cost changes by less than this
    # How GNC's mu grows: "superlinear" (sqrt(mu) * step below 1, then mu * step) needs far fewer
    # outer iterations than "linear" (mu * step) from the small mu a large false loop starts it at.
    gnc_scheduler: Literal["superlinear", "linear"] = "superlinear"
    gnc_mu_step: float = 1.4  # GTSAM's default
    # GNC's inner LM solves, each from the previous step's estimate; a final LM on the accepted
    # edges then converges fully. Cut to 10, the first (near-convex) steps stopped short and GNC
    # dropped true loops (docs/graph.md).
    gnc_inner_iterations: int = 30
    gnc_inner_tol: float = 1e-3
    relative_error_tol: float = 1e-5  # LM stops when the cost decreases by less than this fraction
    anchor_sigma: float = 1e-6  # std dev (rad, m) of the gauge prior that anchor() adds


@dataclass
class Edge:
    """One relative-pose measurement: the pose of j in i's frame, inv(T_world_i) @ T_world_j."""

    i: int
    j: int
    T_ij: np.ndarray  # 4x4
    information: np.ndarray  # 6x6, GTSAM Pose3 tangent order (rotation 3, then translation 3)
    kind: str = "loop"  # free text: "odometry", "loop", "icp", "featuremetric", ...
    robust: bool = True  # True: robust kernel and GNC candidate; False: known inlier


@dataclass
class Prior:
    """An absolute pose measurement of one key (the localizer's, or the gauge anchor)."""

    key: int
    T_world: np.ndarray
    information: np.ndarray  # 6x6, rotation first
    kind: str = "localizer"
    robust: bool = True


@dataclass
class GraphResult:
    poses: dict[int, np.ndarray]  # key -> optimised T_world_cam
    inlier: dict[int, bool]  # id -> accepted, for robust edges and robust priors
    weights: dict[int, float]  # id -> final weight (GNC weight, or the kernel's weight without GNC)
    residuals: dict[int, tuple[float, float]]  # id -> (rotation error rad, translation error m)
    cost_initial: float  # least-squares cost of every edge and prior at the initial values
    cost_final: float  # least-squares cost of the accepted edges and priors at the solution
    iterations: int  # LM iterations of the first solve (GNC runs its own inner solves)
    seconds: float
    components: list[set[int]] = field(default_factory=list)  # connected over accepted edges
    gauge_keys: list[int] = field(default_factory=list)  # keys held at their initial pose (no anchor)
    scale: float = 1.0  # robust residual scale s used for the thresholds (1: the stated covariances)
    supported: list[int] = field(default_factory=list)  # loops a consistent neighbour vouched for (seeding)
    chi2_threshold: float = 0.0  # squared Mahalanobis bound of an inlier: s * chi2_6(inlier_chi2_prob)

    @property
    def rejected(self) -> list[int]:
        return sorted(k for k, ok in self.inlier.items() if not ok)


def psd_information(information) -> tuple[np.ndarray, bool]:
    """The information matrix, symmetrised; if it has a negative eigenvalue (an invalid input: its
    cost is negative along that direction), the matrix with each eigenvalue replaced by its absolute
    value (same eigenvectors). Clipping them to zero instead leaves directions almost free, which
    an otherwise well-constrained graph (cubicle) then drifts along. Returns the matrix and whether
    it was changed."""
    m = np.asarray(information, dtype=np.float64)
    m = 0.5 * (m + m.T)
    values, vectors = np.linalg.eigh(m)
    if values[0] >= 0:
        return m, False
    return (vectors * np.abs(values)) @ vectors.T, True


def chi2_quantile(p: float, dof: int = 6) -> float:
    """x with P(chi2_dof <= x) = p, for even dof (closed-form CDF, then bisection)."""
    assert dof % 2 == 0, "only even degrees of freedom"

    def cdf(x):
        h = x / 2
        return 1.0 - math.exp(-h) * sum(h**k / math.factorial(k) for k in range(dof // 2))

    lo, hi = 0.0, 10.0 * dof + 100.0
    for _ in range(200):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if cdf(mid) < p else (lo, mid)
    return (lo + hi) / 2


def _pose3(T: np.ndarray) -> gtsam.Pose3:
    return gtsam.Pose3(np.asarray(T, dtype=np.float64))


class PoseGraph:
    """Poses (int keys), relative-pose edges and absolute priors; ids are shared by edges and priors."""

    def __init__(self, config: GraphConfig | None = None):
        self.config = config or GraphConfig()
        self.initial: dict[int, np.ndarray] = {}
        self.edges: dict[int, Edge] = {}
        self.priors: dict[int, Prior] = {}
        self._next_id = 0
        self.repaired: list[int] = []  # ids whose information was not positive semi-definite (projected)
        self._isam: gtsam.ISAM2 | None = None
        self._isam_done: set[int] = set()  # ids already handed to iSAM2
        self._isam_keys: set[int] = set()
        self._isam_gauge: dict[int, int] = {}  # key -> iSAM2 factor index of the gauge prior pinning it
        self._isam_scale = 1.0

    # ---- building -------------------------------------------------------------------------------
    def add_pose(self, key: int, T_world_init: np.ndarray) -> None:
        self.initial[int(key)] = np.asarray(T_world_init, dtype=np.float64).copy()

    def add_edge(self, edge: Edge) -> int:
        for k in (edge.i, edge.j):
            if k not in self.initial:
                raise KeyError(f"edge {edge.i}->{edge.j}: pose {k} was not added (add_pose first)")
        information, repaired = psd_information(edge.information)
        id_ = self._add(self.edges, Edge(edge.i, edge.j, edge.T_ij, information, edge.kind, edge.robust))
        if repaired:
            self.repaired.append(id_)
        return id_

    def add_prior(self, key: int, T_world: np.ndarray, information: np.ndarray,
                  robust: bool = True, kind: str = "localizer") -> int:
        """An absolute pose measurement (the localizer's): robust ones are GNC candidates."""
        if key not in self.initial:
            raise KeyError(f"prior on pose {key}, which was not added (add_pose first)")
        information, repaired = psd_information(information)
        id_ = self._add(self.priors, Prior(int(key), np.asarray(T_world, float), information, kind, robust))
        if repaired:
            self.repaired.append(id_)
        return id_

    def anchor(self, key: int, T_world: np.ndarray | None = None) -> int:
        """Fix the gauge: a stiff, non-robust prior holding ``key`` at ``T_world`` (default: its initial pose)."""
        T = self.initial[key] if T_world is None else T_world
        info = np.eye(6) / self.config.anchor_sigma**2
        return self.add_prior(key, T, info, robust=False, kind="anchor")

    def _add(self, table: dict, item) -> int:
        i = self._next_id
        self._next_id += 1
        table[i] = item
        return i

    # ---- factors --------------------------------------------------------------------------------
    def _noise(self, information: np.ndarray, robust: bool, scale: float = 1.0):
        gaussian = gtsam.noiseModel.Gaussian.Information(information)
        c = self.config
        if not robust or c.robust_kernel == "none":
            return gaussian
        kernel = (gtsam.noiseModel.mEstimator.Huber if c.robust_kernel == "huber" else
                  gtsam.noiseModel.mEstimator.Cauchy).Create(c.robust_k * math.sqrt(scale))
        return gtsam.noiseModel.Robust.Create(kernel, gaussian)

    def _factor(self, id_: int, robust_kernels: bool, scale: float = 1.0, weight: float = 1.0):
        """The GTSAM factor of an edge or prior; ``weight`` scales its information (GNC's weights)."""
        if id_ in self.edges:
            e = self.edges[id_]
            noise = self._noise(e.information * weight, robust_kernels and e.robust, scale)
            return gtsam.BetweenFactorPose3(e.i, e.j, _pose3(e.T_ij), noise)
        p = self.priors[id_]
        noise = self._noise(p.information * weight, robust_kernels and p.robust, scale)
        return gtsam.PriorFactorPose3(p.key, _pose3(p.T_world), noise)

    def _is_robust(self, id_: int) -> bool:
        return (self.edges[id_] if id_ in self.edges else self.priors[id_]).robust

    def _gauge_priors(self, ids: list[int]) -> list[int]:
        """The smallest key of every component (over the edges among ``ids``) that no prior among them holds."""
        held = {self.priors[i].key for i in ids if i in self.priors}
        return [min(c) for c in _components(self.initial, [self.edges[i] for i in ids if i in self.edges])
                if not c & held]

    def _build(self, robust_kernels: bool, scale: float = 1.0,
               ids: list[int] | None = None) -> tuple[gtsam.NonlinearFactorGraph, list[int], list[int]]:
        """Graph of the edges and priors ``ids`` (default: all; factor index -> id), plus gauge priors
        for the components they leave unanchored."""
        graph = gtsam.NonlinearFactorGraph()
        ids = sorted(self.edges) + sorted(self.priors) if ids is None else ids
        for i in ids:
            graph.add(self._factor(i, robust_kernels, scale))
        gauge = self._gauge_priors(ids)
        sigma = gtsam.noiseModel.Isotropic.Sigma(6, self.config.anchor_sigma)
        for k in gauge:
            graph.add(gtsam.PriorFactorPose3(k, _pose3(self.initial[k]), sigma))
        return graph, ids, gauge

    def _values(self, poses: dict[int, np.ndarray]) -> gtsam.Values:
        values = gtsam.Values()
        for k, T in poses.items():
            values.insert(k, _pose3(T))
        return values

    def _lm_params(self) -> gtsam.LevenbergMarquardtParams:
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(self.config.max_iterations)
        params.setRelativeErrorTol(self.config.relative_error_tol)
        return params

    # ---- optimisation ---------------------------------------------------------------------------
    def optimize(self, gnc: bool | None = None, initial: dict[int, np.ndarray] | None = None) -> GraphResult:
        """Robust LM (odometry Gaussian, robust edges under the kernel), then GNC-TLS from its result.

        ``initial`` warm-starts from earlier poses (e.g. the previous session's result); keys it
        lacks start from ``add_pose``. Components no prior holds keep their smallest key fixed.
        """
        t0 = time.perf_counter()
        c = self.config
        gnc = c.gnc if gnc is None else gnc
        start = {**self.initial, **{k: v for k, v in (initial or {}).items() if k in self.initial}}
        values = self._values(start)
        robust_ids = [i for i in sorted(self.edges) + sorted(self.priors) if self._is_robust(i)]
        support = self.loop_support() if c.consistency and gnc else None
        trusted = sorted(support.supported) if support is not None and len(support.supported) >= 5 else []
        # the kernel (its width scaled to the residuals at the start) serves step 1 of the plain path;
        # seeded, GNC takes only this graph's known inliers and gauge priors
        kernel_scale = 1.0 if trusted else self.residual_scale(values, robust_ids)
        graph, ids, gauge = self._build(robust_kernels=True, scale=kernel_scale)
        if trusted:
            # 1. Seeded: robust LM on the odometry and the loops a consistent neighbour vouches for.
            estimate, iterations = self._seeded_start(values, trusted)
            log.debug("pose graph: %d of %d loops consistent with a neighbour (%d pairs); seeded LM %.1f s",
                      len(trusted), sum(e.robust for e in self.edges.values()), support.pairs,
                      time.perf_counter() - t0)
        else:
            # 1. LM with the robust kernel, from the initial values and (least_squares_start) from the
            # plain least-squares solution; the lower robust cost wins.
            starts = {"the initial values": values}
            if c.least_squares_start and c.robust_kernel != "none" and robust_ids:
                plain, _, _ = self._build(robust_kernels=False)
                starts["least squares"] = gtsam.LevenbergMarquardtOptimizer(plain, values, self._lm_params()).optimize()
            estimate, iterations = self._lowest_robust_cost(graph, starts)
            log.debug("pose graph: robust LM %d iterations, %.1f s", iterations, time.perf_counter() - t0)
        # 2. The inlier threshold: chi2_6(p), times the residual scale at that solution (of the
        # trusted loops when seeded: false loops cannot inflate it).
        scale = (self.residual_scale(estimate, trusted, fitted=trusted) if trusted
                 else self.residual_scale(estimate, robust_ids))
        chi2 = scale * chi2_quantile(c.inlier_chi2_prob)
        # 3. GNC from the robust solution; odometry, anchors and gauge priors are known inliers.
        if gnc and robust_ids:
            # the wider bound only for loops at least two neighbours agree with
            strong = {i for i in trusted if support.neighbours.get(i, 0) >= c.widen_min_neighbours}
            widen_by = self._supported_widening(estimate, robust_ids, trusted, chi2) if strong else 1.0
            estimate, w, threshold = self._gnc(graph, ids, estimate, 0.5 * chi2, strong, widen_by)
            chi2, scale = 2 * threshold, 2 * threshold / chi2_quantile(c.inlier_chi2_prob)
            weights = {ids[n]: float(w[n]) for n in range(len(ids)) if self._is_robust(ids[n])}
            inlier = {i: weights[i] >= c.reject_weight for i in weights}
            # 4. Plain LM on the accepted edges and priors, from GNC's estimate.
            final = gtsam.NonlinearFactorGraph()
            for n in range(graph.size()):
                if n >= len(ids) or inlier.get(ids[n], True):
                    final.add(graph.at(n) if n >= len(ids) else self._factor(ids[n], False))
            estimate = gtsam.LevenbergMarquardtOptimizer(final, estimate, self._lm_params()).optimize()
        else:
            d2 = dict(zip(robust_ids, self._squared_errors(estimate, robust_ids)))
            kernel = self._noise(np.eye(6), True, scale)
            weights = {i: float(kernel.robust().weight(math.sqrt(d2[i]))) if c.robust_kernel != "none" else 1.0
                       for i in robust_ids}
            inlier = {i: d2[i] <= chi2 for i in robust_ids}
        poses = {k: estimate.atPose3(k).matrix() for k in self.initial}
        accepted = [i for i in ids if inlier.get(i, True)]
        result = GraphResult(
            poses=poses, inlier=inlier, weights=weights, residuals=self.residuals(poses),
            cost_initial=self.cost(start), cost_final=self.cost(poses, accepted), iterations=iterations,
            seconds=time.perf_counter() - t0, scale=scale, chi2_threshold=chi2,
            components=_components(self.initial, [self.edges[i] for i in accepted if i in self.edges]),
            gauge_keys=gauge, supported=trusted)
        if result.rejected:
            log.info("pose graph: %d of %d robust edges/priors rejected", len(result.rejected), len(inlier))
        if len(result.components) > 1:
            log.warning("pose graph: %d disconnected components (sizes %s)", len(result.components),
                        sorted((len(s) for s in result.components), reverse=True))
        return result

    def loop_support(self) -> LoopSupport:
        """Which loops a neighbouring loop closes a consistent cycle with (loop_consistency.py)."""
        c = self.config
        odometry = [(e.i, e.j, e.T_ij, e.information) for e in self.edges.values() if not e.robust]
        loops = [(i, e.i, e.j, e.T_ij, e.information) for i, e in self.edges.items() if e.robust]
        return loop_support(self.initial, odometry, loops, c.consistency_window, c.consistency_k,
                            z=c.consistency_z)

    def _supported_widening(self, values: gtsam.Values, robust_ids: list[int], trusted: list[int],
                            chi2: float) -> float:
        """How much wider GNC's bound is for the supported loops: ``supported_threshold``, cut to half
        the median d^2 of the unsupported ones at ``values`` (over the bound), at least 1."""
        c = self.config
        vouched = set(trusted)
        d2 = self._squared_errors(values, [i for i in robust_ids if i not in vouched])
        if not d2:
            return c.supported_threshold
        return float(np.clip(0.5 * np.median(d2) / chi2, 1.0, max(c.supported_threshold, 1.0)))

    def _seeded_start(self, values: gtsam.Values, trusted: list[int]) -> tuple[gtsam.Values, int]:
        """Robust LM on the known inliers and ``trusted`` only, from ``values``, from the least-squares
        solution of the same graph and (``chordal_start``) from its chordal initialisation; the
        lowest robust cost wins. Components of that graph that no prior holds are held at their start."""
        chosen = [i for i in sorted(self.edges) + sorted(self.priors) if not self._is_robust(i)] + trusted
        # the supported loops are nearly all true: least squares first escapes the poor minima a
        # robust kernel stops in from far-off initial values (cubicle's are all identity); the
        # kernel's width comes from the residuals there
        plain, _, _ = self._build(robust_kernels=False, ids=chosen)
        ls = gtsam.LevenbergMarquardtOptimizer(plain, values, self._lm_params()).optimize()
        graph, _, _ = self._build(robust_kernels=True, scale=self.residual_scale(ls, trusted, fitted=trusted),
                                  ids=chosen)
        starts = {"the start": values, "least squares": ls}
        if self.config.chordal_start and (chordal := self._chordal(plain, values)) is not None:
            starts["chordal"] = chordal
        return self._lowest_robust_cost(graph, starts)

    def _chordal(self, plain: gtsam.NonlinearFactorGraph, fallback: gtsam.Values) -> gtsam.Values | None:
        """GTSAM's chordal initialisation (InitializePose3) of a Gaussian graph, with ``fallback``'s
        pose for any key it leaves out; None where GTSAM refuses the graph."""
        try:
            chordal = gtsam.InitializePose3.initialize(plain)
        except RuntimeError as err:  # e.g. a near-degenerate information GTSAM's initialiser cannot take
            log.debug("pose graph: no chordal initialisation (%s)", str(err).splitlines()[0] if str(err) else err)
            return None
        start = gtsam.Values()
        for k in self.initial:
            start.insert(k, chordal.atPose3(k) if chordal.exists(k) else fallback.atPose3(k))
        return start

    def _lowest_robust_cost(self, graph: gtsam.NonlinearFactorGraph,
                            starts: dict[str, gtsam.Values]) -> tuple[gtsam.Values, int]:
        """LM on ``graph`` from each start; the lowest cost wins (the first on a tie). Returns it and
        the LM iterations from the first start (``GraphResult.iterations``)."""
        estimate, best, iterations = None, math.inf, None
        for name, start in starts.items():
            lm = gtsam.LevenbergMarquardtOptimizer(graph, start, self._lm_params())
            candidate = lm.optimize()
            cost = graph.error(candidate)
            iterations = lm.iterations() if iterations is None else iterations
            if len(starts) > 1:
                log.debug("pose graph: robust cost %.6g from %s", cost, name)
            if cost < best:
                estimate, best = candidate, cost
        return estimate, iterations

    def residual_scale(self, values: gtsam.Values, ids: list[int], fitted: list[int] | None = None) -> float:
        """Robust scale s of the stated covariances (s > 1: they are over-confident) at ``values``,
        from the robust edges/priors ``ids``; ``fitted``: the robust ones the solution was fitted to
        (default: all), for the redundancy."""
        if not self.config.estimate_scale or len(ids) < 5:
            return 1.0
        return self._scale_of(self._squared_errors(values, ids), fitted)

    def _squared_errors(self, values: gtsam.Values, ids: list[int]) -> list[float]:
        """Squared Mahalanobis error d^2 (twice GTSAM's factor error) of each edge or prior ``ids`` at ``values``."""
        return [2.0 * self._factor(i, False).error(values) for i in ids]

    def _scale_of(self, d2, fitted: list[int] | None = None) -> float:
        """s = median d^2 / (median of chi2_6 * redundancy), at least ``min_scale``.

        The redundancy (m - n + c) / m (m edges and priors, n poses, c components) is the share of a
        least-squares residual the fit leaves: in a graph with few loops the odometry absorbs most of
        each loop's error, and without it the scale (so the threshold) would come out far too small.
        """
        if not self.config.estimate_scale or len(d2) < 5:
            return 1.0
        used = set(fitted) if fitted is not None else None
        edges = [e for i, e in self.edges.items() if used is None or not e.robust or i in used]
        priors = [p for i, p in self.priors.items()
                  if p.kind != "anchor" and (used is None or not p.robust or i in used)]
        m = len(edges) + len(priors)
        redundancy = (m - len(self.initial) + len(_components(self.initial, edges))) / m
        return float(max(np.median(d2) / (chi2_quantile(0.5) * max(redundancy, 1e-3)), self.config.min_scale, 1e-12))

    def _gnc(self, graph, ids: list[int], start: gtsam.Values, threshold: float,
             widen: set[int] = frozenset(), widen_by: float = 1.0) -> tuple[gtsam.Values, np.ndarray, float]:
        """GNC (TLS or GM; Yang et al., RA-L 2020) from ``start``: non-robust factors and gauge priors
        are known inliers; ``threshold`` is on GTSAM's factor error (0.5 d^2), so it is half the
        chi-square bound. Each outer step reweights the robust edges (a weight w scales an edge's
        information) and runs a short LM from the previous step's estimate. GTSAM's GncOptimizer starts
        every inner solve from the initial values instead, which made it 40-500x plain LM on the g2o
        benchmarks; warm starts need one or two LM iterations a step.
        With ``gnc_rescale`` the threshold follows the residual scale at each step's estimate. Edges
        and priors in ``widen`` (the loops a consistent neighbour vouches for) get ``widen_by`` times
        the threshold. Returns the estimate, one weight per factor of ``graph`` (1 for known inliers) and the final
        threshold."""
        c = self.config
        robust = [n for n in range(len(ids)) if self._is_robust(ids[n])]
        gaussian = {n: self._factor(ids[n], False) for n in robust}
        known = gtsam.NonlinearFactorGraph()
        for n in range(graph.size()):
            if n >= len(ids) or not self._is_robust(ids[n]):
                known.add(graph.at(n) if n >= len(ids) else self._factor(ids[n], False))
        weights = np.ones(graph.size())
        inner = self._lm_params()
        inner.setMaxIterations(c.gnc_inner_iterations)
        inner.setRelativeErrorTol(c.gnc_inner_tol)
        estimate = start
        u2 = np.array([gaussian[n].error(estimate) for n in robust])
        tls = c.loss == "tls"
        factor = np.array([widen_by if ids[n] in widen else 1.0 for n in robust])
        bound = threshold * factor  # per robust factor
        if not robust or np.all(2 * u2 <= bound):
            return estimate, weights, threshold  # every robust edge is already an inlier: nothing to do
        out = 2 * u2 > bound
        mu = float(np.min(bound[out] / (2 * u2[out] - bound[out]))) if tls else float(np.max(2 * u2 / bound))
        t0, previous = time.perf_counter(), None
        for step in range(c.gnc_max_iterations):
            if tls:  # closed-form TLS weights at this mu
                lo, hi = mu / (mu + 1) * bound, (mu + 1) / mu * bound
                w = np.clip(np.sqrt(bound * mu * (mu + 1) / np.maximum(u2, 1e-300)) - mu, 0.0, 1.0)
                w = np.where(u2 <= lo, 1.0, np.where(u2 >= hi, 0.0, w))
            else:  # Geman-McClure
                w = (mu * bound / (u2 + mu * bound)) ** 2
            weighted = gtsam.NonlinearFactorGraph(known)
            for n, wn in zip(robust, w):
                if wn > 1e-8:
                    weighted.add(self._factor(ids[n], False, weight=float(wn)))
            estimate = gtsam.LevenbergMarquardtOptimizer(weighted, estimate, inner).optimize()
            u2 = np.array([gaussian[n].error(estimate) for n in robust])
            cost = weighted.error(estimate)
            # binary weights say "done" only near TLS proper (mu >= 1): at a tiny mu (set by one huge
            # residual) every weight is close to 0
            binary = tls and mu >= 1 and np.all((w < 1e-3) | (w > 1 - 1e-3))
            log.debug("pose graph: GNC step %d, mu %.3g, %d of %d weights >= 0.5, weighted cost %.6g",
                      step, mu, int((w >= 0.5).sum()), len(w), cost)
            if c.gnc_rescale:  # the bound at this estimate: smaller once false loops stop bending it
                rescaled = 0.5 * chi2_quantile(c.inlier_chi2_prob) * self._scale_of(2 * u2)
                if abs(rescaled - threshold) > 1e-2 * threshold:
                    threshold, binary, previous = rescaled, False, None
                    bound = threshold * factor
            # the cost only says "done" once the surrogate is close to the real loss (mu >= 1): at small
            # mu all weights are alike and warm-started solves barely change the cost
            settled = previous is not None and abs(previous - cost) <= c.gnc_cost_tol * max(previous, 1e-12)
            if binary or (settled and (mu >= 1 if tls else mu <= 1)):
                break
            previous = cost
            if tls:
                mu = (math.sqrt(mu) * c.gnc_mu_step if c.gnc_scheduler == "superlinear" and mu < 1
                      else mu * c.gnc_mu_step)
            else:
                mu = max(1.0, mu / c.gnc_mu_step)
        weights[robust] = w
        log.debug("pose graph: GNC %d steps, %.1f s, threshold %.3g", step + 1, time.perf_counter() - t0, threshold)
        return estimate, weights, threshold

    def update(self) -> GraphResult:
        """Incremental path (iSAM2): add the edges, priors and poses new since the last call.

        Robust edges keep their kernel (Cauchy/Huber) but there is no GNC here: this is the fast
        path while videos arrive; run ``optimize()`` at the end of a session to reject false loops.
        The first call anchors every unanchored component, as ``optimize`` does.
        """
        t0 = time.perf_counter()
        if self._isam is None:
            params = gtsam.ISAM2Params()
            params.setRelinearizeThreshold(1e-3)
            params.relinearizeSkip = 1
            self._isam = gtsam.ISAM2(params)
            # The kernel width is fixed at the first call, from the residuals at the initial poses.
            self._isam_scale = self.residual_scale(self._values(self.initial),
                                                   [i for i in {**self.edges, **self.priors} if self._is_robust(i)])
        new_ids = [i for i in sorted(self.edges) + sorted(self.priors) if i not in self._isam_done]
        graph = gtsam.NonlinearFactorGraph()
        for i in new_ids:
            graph.add(self._factor(i, robust_kernels=True, scale=self._isam_scale))
        # One gauge prior per component that no prior holds: a component that an earlier call pinned
        # and that new edges join to a held one (or to another pinned one) loses its pin, or the pin
        # and the anchor would pull the joined component apart.
        held = {p.key for p in self.priors.values()}
        gauge, stale = [], []
        for c in _components(self.initial, self.edges.values()):
            pinned = sorted(c & self._isam_gauge.keys())
            stale += pinned if c & held else pinned[1:]
            if not c & held and not pinned:
                gauge.append(min(c))
        sigma = gtsam.noiseModel.Isotropic.Sigma(6, self.config.anchor_sigma)
        for k in gauge:
            graph.add(gtsam.PriorFactorPose3(k, _pose3(self.initial[k]), sigma))
        new_keys = [k for k in self.initial if k not in self._isam_keys]
        result = self._isam.update(graph, self._values({k: self.initial[k] for k in new_keys}),
                                   [self._isam_gauge.pop(k) for k in stale])
        added = list(result.getNewFactorsIndices())
        self._isam_gauge.update(zip(gauge, added[len(new_ids):]))
        # Extra relinearisation steps until the estimate settles, so the result matches batch LM.
        prev = None
        for it in range(self.config.max_iterations):
            cost = self._isam.calculateEstimate()
            err = self._isam.getFactorsUnsafe().error(cost)
            if prev is not None and abs(prev - err) <= self.config.relative_error_tol * max(prev, 1e-12):
                break
            prev = err
            self._isam.update()
        self._isam_done.update(new_ids)
        self._isam_keys.update(new_keys)
        estimate = self._isam.calculateEstimate()
        poses = {k: estimate.atPose3(k).matrix() for k in self.initial}
        robust = [i for i in self._isam_done if self._is_robust(i)]
        d2 = dict(zip(robust, self._squared_errors(estimate, robust)))
        scale = self.residual_scale(estimate, robust)
        inlier = {i: d2[i] <= scale * chi2_quantile(self.config.inlier_chi2_prob) for i in robust}
        return GraphResult(poses=poses, inlier=inlier, weights={i: float(inlier[i]) for i in robust},
                           residuals=self.residuals(poses), cost_initial=float("nan"),
                           cost_final=self.cost(poses, [i for i in self._isam_done if inlier.get(i, True)]),
                           iterations=it + 1, seconds=time.perf_counter() - t0, scale=scale,
                           chi2_threshold=scale * chi2_quantile(self.config.inlier_chi2_prob),
                           components=_components(self.initial, [self.edges[i] for i in self._isam_done
                                                                 if i in self.edges and inlier.get(i, True)]),
                           gauge_keys=sorted(self._isam_gauge))

    # ---- reading results ------------------------------------------------------------------------
    def cost(self, poses: dict[int, np.ndarray], ids: list[int] | None = None) -> float:
        """Least-squares cost 0.5 * sum of squared Mahalanobis errors (GTSAM's error) of edges/priors ``ids``."""
        ids = sorted(self.edges) + sorted(self.priors) if ids is None else ids
        graph = gtsam.NonlinearFactorGraph()
        for i in ids:
            graph.add(self._factor(i, robust_kernels=False))
        return float(graph.error(self._values(poses)))

    def residuals(self, poses: dict[int, np.ndarray]) -> dict[int, tuple[float, float]]:
        """id -> (rotation error rad, translation error m) of every edge and prior at ``poses``."""
        pairs = {i: (e.T_ij, np.linalg.inv(poses[e.i]) @ poses[e.j]) for i, e in self.edges.items()}
        pairs |= {i: (p.T_world, poses[p.key]) for i, p in self.priors.items()}
        out = {}
        for i, (T_expected, T_found) in pairs.items():
            metres, degrees = pose_difference(T_expected, T_found)
            out[i] = (math.radians(degrees), metres)
        return out

    # ---- g2o ------------------------------------------------------------------------------------
    def to_g2o(self) -> str:
        """g2o text: VERTEX_SE3:QUAT, EDGE_SE3:QUAT and EDGE_SE3_PRIOR with full information.

        g2o orders the information translation first, then rotation; a ``# a2s`` comment before
        each edge keeps its kind and robust flag (g2o and gtsam.readG2o skip comments).
        """
        lines = ["PARAMS_SE3OFFSET 0 0 0 0 0 0 0 1"] if self.priors else []
        for k in sorted(self.initial):
            lines.append(f"VERTEX_SE3:QUAT {k} {_pose_text(self.initial[k])}")
        for i in sorted(self.edges):
            e = self.edges[i]
            lines.append(f"# a2s kind={e.kind} robust={int(e.robust)}")
            lines.append(f"EDGE_SE3:QUAT {e.i} {e.j} {_pose_text(e.T_ij)} {_info_text(e.information)}")
        for i in sorted(self.priors):
            p = self.priors[i]
            lines.append(f"# a2s kind={p.kind} robust={int(p.robust)}")
            lines.append(f"EDGE_SE3_PRIOR {p.key} 0 {_pose_text(p.T_world)} {_info_text(p.information)}")
        return "\n".join(lines) + "\n"

    def write_g2o(self, path: str | Path) -> None:
        path = Path(path)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(self.to_g2o())
        tmp.replace(path)

    @classmethod
    def from_g2o(cls, text_or_path: str | Path, config: GraphConfig | None = None) -> PoseGraph:
        """Read g2o text (or a file). Without an ``# a2s`` tag, an edge between consecutive vertices
        (|j - i| = 1) is odometry (known inlier) and any other is a robust loop, the convention of the
        standard benchmarks; where that chain has a gap (no edge between k and k + 1, as in cubicle),
        the shortest untagged edge spanning the gap is odometry too, so that the known inliers still
        connect the graph (``bridge_gaps``)."""
        text = str(text_or_path)
        if "\n" not in text and Path(text).exists():
            text = Path(text).read_text()
        graph = cls(config)
        tag, untagged = None, []
        for line in text.splitlines():
            tok = line.split()
            if not tok:
                continue
            if tok[0] == "#" and len(tok) >= 4 and tok[1] == "a2s":
                kv = dict(t.split("=", 1) for t in tok[2:])
                tag = (kv["kind"], kv["robust"] == "1")
            elif tok[0] == "VERTEX_SE3:QUAT":
                v = [float(x) for x in tok[2:9]]
                graph.add_pose(int(tok[1]), pose_from_quat_trans(v[3:7], v[0:3]))
            elif tok[0] == "EDGE_SE3:QUAT":
                i, j = int(tok[1]), int(tok[2])
                v = [float(x) for x in tok[3:31]]
                kind, robust = tag or (("odometry", False) if abs(j - i) == 1 else ("loop", True))
                edge_id = graph.add_edge(Edge(i, j, pose_from_quat_trans(v[3:7], v[0:3]), info_from_g2o(v[7:28]),
                                              kind, robust))
                if tag is None:
                    untagged.append(edge_id)
                tag = None
            elif tok[0] == "EDGE_SE3_PRIOR":
                v = [float(x) for x in tok[3:31]]
                kind, robust = tag or ("localizer", True)
                graph.add_prior(int(tok[1]), pose_from_quat_trans(v[3:7], v[0:3]), info_from_g2o(v[7:28]), robust, kind)
                tag = None
        bridged = bridge_gaps(graph, untagged)
        if bridged:
            log.info("pose graph: %d gaps between consecutive vertices bridged by %d edges taken as odometry",
                     *bridged)
        if graph.repaired:
            log.warning("pose graph: %d of %d information matrices in the g2o input were not positive "
                        "semi-definite (e.g. edge/prior id %d); their negative eigenvalues were replaced by "
                        "their absolute values", len(graph.repaired),
                        len(graph.edges) + len(graph.priors), graph.repaired[0])
        return graph


def bridge_gaps(graph: PoseGraph, edge_ids: list[int]) -> tuple[int, int]:
    """Where no edge joins consecutive vertices k and k + 1, mark the shortest of ``edge_ids`` that
    spans the gap (i <= k < j; the first in the file among equals) as odometry, a known inlier.
    Returns (gaps, edges marked); gaps no edge spans stay gaps."""
    if not edge_ids:
        return 0, 0
    edges = [graph.edges[e] for e in edge_ids]
    lo = np.array([min(e.i, e.j) for e in edges])
    hi = np.array([max(e.i, e.j) for e in edges])
    joined = set(lo[hi - lo == 1].tolist())
    gaps = [k for k in sorted(graph.initial) if k + 1 in graph.initial and k not in joined]
    marked = set()
    for k in gaps:
        spans = np.nonzero((lo <= k) & (hi > k))[0]
        if len(spans):
            marked.add(int(spans[np.argmin(hi[spans] - lo[spans])]))
    for n in marked:
        edges[n].kind, edges[n].robust = "odometry", False
    return len(gaps), len(marked)


# ---- g2o information order: g2o (t, r) <-> GTSAM (r, t) -------------------------------------------
_SWAP = np.r_[3:6, 0:3]  # index permutation between the two orders (its own inverse)
_UPPER = np.triu_indices(6)  # row-major upper triangle, g2o's order of the 21 entries


def info_from_g2o(upper21) -> np.ndarray:
    """GTSAM-order 6x6 information from g2o's 21 upper-triangular entries (translation first)."""
    m = np.zeros((6, 6))
    m[_UPPER] = upper21
    m = m + np.triu(m, 1).T
    return m[np.ix_(_SWAP, _SWAP)]


def info_to_g2o(information: np.ndarray) -> np.ndarray:
    """g2o's 21 upper-triangular entries (translation first) of a GTSAM-order 6x6 information."""
    return np.asarray(information)[np.ix_(_SWAP, _SWAP)][_UPPER]


def _pose_text(T: np.ndarray) -> str:
    return " ".join(f"{x:.17g}" for x in (*T[:3, 3], *rot_to_quat(T[:3, :3])))


def _info_text(information: np.ndarray) -> str:
    return " ".join(f"{x:.17g}" for x in info_to_g2o(information))


def _components(keys, edges) -> list[set[int]]:
    """Connected components (union-find) of ``keys`` over ``edges``, largest first."""
    parent = {k: k for k in keys}

    def root(k):
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    for e in edges:
        a, b = root(e.i), root(e.j)
        if a != b:
            parent[max(a, b)] = min(a, b)
    groups: dict[int, set[int]] = {}
    for k in keys:
        groups.setdefault(root(k), set()).add(k)
    return sorted(groups.values(), key=lambda s: (-len(s), min(s)))


# ---- every frame between its keyframes -----------------------------------------------------------
def between_keyframes(T_odom: np.ndarray, keyframes, T_new_kf: np.ndarray) -> np.ndarray:
    """Every frame placed from its odometry and its two neighbouring keyframes' new poses.

    Between keyframes a and b, the graph corrects the odometry's a-to-b motion by F (in a's frame:
    T_new_a⁻¹ T_new_b = F · T_odom_a⁻¹ T_odom_b); a frame s of the way from a to b gets s of it,
    T_new = T_new_a · Exp(s · Log F) · T_odom_a⁻¹ T_odom, so the odometry's drift between the two is
    spread over the frames instead of jumping at the midpoint. Frames before the first or after the
    last keyframe follow it rigidly. ``T_odom`` is (N, 4, 4), ``keyframes`` the K sorted frame indices,
    ``T_new_kf`` their (K, 4, 4) new poses.
    """
    kf = np.asarray(keyframes, dtype=np.int64)
    inv_odom_kf = np.linalg.inv(T_odom[kf])
    # Log F of each pair of consecutive keyframes a, a + 1
    log_F = [gtsam.Pose3.Logmap(gtsam.Pose3(np.linalg.inv(T_new_kf[a]) @ T_new_kf[a + 1]
                                            @ np.linalg.inv(inv_odom_kf[a] @ T_odom[kf[a + 1]])))
             for a in range(len(kf) - 1)]
    out = np.empty_like(np.asarray(T_odom, dtype=np.float64))
    for n in range(len(T_odom)):
        a = max(int(np.searchsorted(kf, n, side="right")) - 1, 0)  # the last keyframe at or before n
        step = np.eye(4)
        if a + 1 < len(kf) and n > kf[a]:
            step = gtsam.Pose3.Expmap((n - kf[a]) / (kf[a + 1] - kf[a]) * log_F[a]).matrix()
        out[n] = T_new_kf[a] @ step @ inv_odom_kf[a] @ T_odom[n]
    return out
