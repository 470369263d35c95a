"""Robust back end on the standard 3-D pose graphs, with random false loop closures added.

For each graph in ../shared/data/posegraph-g2o: (a) baseline: plain LM (Gaussian noise on every
edge, no GNC) on the clean graph; (b) for each fraction f, the clean graph plus round(f * number of
loop edges) false loops, optimised with the default GraphConfig (robust LM, then GNC-TLS with the
odometry, j = i + 1, as known inliers). False loops join uniformly random vertex pairs with
|i - j| > 1, a uniformly random rotation, a translation uniform in the clean solution's bounding
box (centred, +-half its extent) and the information of a randomly chosen true loop. Seeded.

Cost ratio = cost of the clean graph's edges at the GNC solution / the same at the clean LM
solution (GTSAM's error, 0.5 * sum of squared Mahalanobis errors); cost_ratio_best divides by the
lowest of that, the clean graph's cost through the robust back end and plain LM on the clean graph
from GTSAM's chordal initialisation (plain LM from the file's initial values can stop in a poor
local minimum). Both run in this process, so the
time ratio GNC / clean LM is meaningful on a noisy machine. Also: incremental (iSAM2, the graph fed
in four sessions by vertex id) against batch LM with the same kernel.

    python bench/bench_graph.py                         # every graph, f = 0.1 and 0.3
    python bench/bench_graph.py --graph parking-garage  # one graph; merges into the JSON
    python bench/bench_graph.py --set gnc_rescale=true --tag rescale   # another GraphConfig
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import gtsam
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from a2s_slam.config import load_config  # noqa: E402
from a2s_slam.geometry import pose_from_quat_trans  # noqa: E402
from a2s_slam.graph import Edge, GraphConfig, PoseGraph, info_from_g2o, info_to_g2o  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "posegraph-g2o"
OUT = ROOT / "bench" / "results" / "graph.json"
GRAPHS = ["cubicle", "parking-garage", "sphere_bignoise_vertex3", "torus3D"]


def planar_cross_terms(text: str) -> tuple[str, int]:
    """cubicle.g2o as distributed has 5,021 indefinite information matrices, all of one pattern: the
    off-diagonal entries sit at (z, qx) and (z, qy), where a planar graph's (x, yaw) and (y, yaw)
    belong, and those are zero. Moved there, every one of them is positive definite; an edge that
    does not match the pattern exactly is left alone (from_g2o then repairs what is still
    indefinite). Returns the text and how many edges it changed."""
    # GTSAM order (qx, qy, qz, x, y, z): the pattern's (x, y), (z, qx), (z, qy), and where the last two go
    pattern = np.zeros((6, 6), bool)
    pattern[3, 4] = pattern[0, 5] = pattern[1, 5] = True
    lines, changed = [], 0
    for line in text.splitlines():
        tok = line.split()
        if tok and tok[0] == "EDGE_SE3:QUAT" and len(tok) == 31:
            M = info_from_g2o(np.array(tok[10:31], float))
            off = np.triu(M, 1) != 0
            if not (off & ~pattern).any() and off[0, 5] and off[1, 5]:
                N = M.copy()
                N[2, 3] = N[3, 2] = M[0, 5]
                N[2, 4] = N[4, 2] = M[1, 5]
                N[0, 5] = N[5, 0] = N[1, 5] = N[5, 1] = 0.0
                if np.linalg.eigvalsh(M).min() < 0 < np.linalg.eigvalsh(N).min():
                    tok[10:31] = [repr(float(x)) for x in info_to_g2o(N)]
                    line, changed = " ".join(tok), changed + 1
        lines.append(line)
    return "\n".join(lines) + "\n", changed


def add_false_loops(graph: PoseGraph, fraction: float, extent: np.ndarray, seed: int) -> list[int]:
    rng = np.random.default_rng(seed)
    loops = [e for e in graph.edges.values() if e.robust]
    keys = sorted(graph.initial)
    ids = []
    for _ in range(round(fraction * len(loops))):
        while True:
            a, b = rng.choice(len(keys), 2, replace=False)
            if abs(keys[a] - keys[b]) > 1:
                break
        q = rng.normal(size=4)
        T = pose_from_quat_trans(q / np.linalg.norm(q), rng.uniform(-extent / 2, extent / 2))
        info = loops[rng.integers(len(loops))].information
        # the file's loops' kind: nothing but its geometry tells a false loop apart
        ids.append(graph.add_edge(Edge(int(keys[a]), int(keys[b]), T, info, kind="loop", robust=True)))
    return ids


def chordal_lm_cost(graph: PoseGraph) -> float:
    """Cost of plain LM on every edge from GTSAM's chordal initialisation (nan if GTSAM refuses it)."""
    factors, _, _ = graph._build(robust_kernels=False)
    start = graph._chordal(factors, graph._values(graph.initial))
    if start is None:
        return float("nan")
    estimate = gtsam.LevenbergMarquardtOptimizer(factors, start, graph._lm_params()).optimize()
    return graph.cost({k: estimate.atPose3(k).matrix() for k in graph.initial})


def pose_gap(a: dict, b: dict) -> tuple[float, float]:
    """Largest rotation (rad) and translation (m) difference between two pose sets."""
    rot = max(np.arccos(np.clip((np.trace(a[k][:3, :3].T @ b[k][:3, :3]) - 1) / 2, -1, 1)) for k in a)
    return float(rot), float(max(np.linalg.norm(a[k][:3, 3] - b[k][:3, 3]) for k in a))


def bench_graph(name: str, fractions: list[float], seed: int, config: GraphConfig) -> dict:
    text, moved = planar_cross_terms((DATA / f"{name}.g2o").read_text())
    if moved:
        print(f"{name}: {moved} information matrices with misplaced planar cross terms corrected", flush=True)
    clean = PoseGraph.from_g2o(text, GraphConfig(gnc=False, robust_kernel="none"))
    n_loops = sum(e.robust for e in clean.edges.values())
    t = time.perf_counter()
    base = clean.optimize()
    t_lm = time.perf_counter() - t
    clean_ids = sorted(clean.edges)
    cost_clean = clean.cost(base.poses, clean_ids)
    P = np.array([T[:3, 3] for T in base.poses.values()])
    row = dict(vertices=len(clean.initial), edges=len(clean.edges), loops=n_loops, cross_terms_moved=moved,
               indefinite_repaired=len(clean.repaired), lm_cost=cost_clean,
               lm_seconds=t_lm, lm_iterations=base.iterations, runs=[])
    # The clean graph through the robust back end too: plain LM can stop in a poor local minimum
    # (sphere_bignoise), so "the clean graph's optimised cost" is the lower of the two.
    t = time.perf_counter()
    robust_clean = PoseGraph.from_g2o(text, config)
    rc = robust_clean.optimize()
    row.update(robust_clean_cost=clean.cost(rc.poses, clean_ids), robust_clean_seconds=time.perf_counter() - t,
               robust_clean_rejected=len(rc.rejected))
    # ... and plain LM from GTSAM's chordal initialisation (torus3D: LM from the file's initial values
    # stops at 2.5x the cost this finds)
    t = time.perf_counter()
    row["chordal_clean_cost"] = chordal_lm_cost(clean)
    row["chordal_clean_seconds"] = time.perf_counter() - t
    best = min(cost_clean, row["robust_clean_cost"], row["chordal_clean_cost"])
    row["best_clean_cost"] = best
    print(f"{name}: {row['vertices']} vertices, {row['edges']} edges; clean LM cost {cost_clean:.6g} in {t_lm:.2f} s; "
          f"clean through the robust back end {row['robust_clean_cost']:.6g} ({len(rc.rejected)} rejected); "
          f"clean LM from the chordal initialisation {row['chordal_clean_cost']:.6g}", flush=True)
    for f in fractions:
        graph = PoseGraph.from_g2o(text, config)
        false = set(add_false_loops(graph, f, P.max(0) - P.min(0), seed))
        t = time.perf_counter()
        res = graph.optimize()
        t_gnc = time.perf_counter() - t
        rejected = set(res.rejected)
        run = dict(fraction=f, false_loops=len(false), flagged=len(rejected & false),
                   recall=len(rejected & false) / max(len(false), 1), false_positives=len(rejected - false),
                   cost_ratio=graph.cost(res.poses, clean_ids) / cost_clean,
                   cost_ratio_best=graph.cost(res.poses, clean_ids) / best, gnc_seconds=t_gnc,
                   time_ratio=t_gnc / t_lm, scale=res.scale, chi2_threshold=res.chi2_threshold)
        row["runs"].append(run)
        print(f"  +{f:.0%} false loops ({len(false)}): flagged {run['flagged']} ({run['recall']:.1%}), "
              f"{run['false_positives']} true edges rejected, cost ratio {run['cost_ratio']:.5f} "
              f"(to the better clean solution {run['cost_ratio_best']:.5f}), "
              f"GNC {t_gnc:.1f} s = {run['time_ratio']:.1f}x LM", flush=True)
    return row


def bench_incremental(name: str, sessions: int = 4) -> dict:
    """Feed the graph to iSAM2 in ``sessions`` chunks by vertex id; compare with batch LM (Cauchy)."""
    full = PoseGraph.from_g2o(DATA / f"{name}.g2o", GraphConfig(gnc=False, estimate_scale=False))
    t = time.perf_counter()
    batch = full.optimize()
    t_batch = time.perf_counter() - t
    keys = sorted(full.initial)
    inc = PoseGraph(full.config)
    t_inc, per, added = 0.0, [], set()
    for s in range(sessions):
        hi = keys[min(len(keys) - 1, (s + 1) * len(keys) // sessions - 1)]
        for k in keys:
            if k <= hi and k not in inc.initial:
                inc.add_pose(k, full.initial[k])
        for i, e in full.edges.items():
            if max(e.i, e.j) <= hi and i not in added:
                inc.add_edge(e)
                added.add(i)
        t = time.perf_counter()
        res = inc.update()
        per.append(time.perf_counter() - t)
        t_inc += per[-1]
    rot, trans = pose_gap(res.poses, batch.poses)
    out = dict(graph=name, sessions=sessions, batch_seconds=t_batch, isam2_seconds=per,
               isam2_total_seconds=t_inc, max_rotation_gap_rad=rot, max_translation_gap_m=trans,
               cost_batch=full.cost(batch.poses), cost_isam2=full.cost(res.poses))
    print(f"incremental {name}: iSAM2 in {sessions} sessions {t_inc:.1f} s (last {per[-1]:.1f} s) vs batch "
          f"{t_batch:.1f} s; max gap {rot:.2e} rad, {trans:.2e} m; cost {out['cost_isam2']:.6g} vs "
          f"{out['cost_batch']:.6g}", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--graph", action="append", choices=GRAPHS, help="default: all")
    ap.add_argument("--fractions", type=float, nargs="+", default=[0.1, 0.3])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--incremental", default="parking-garage", help="graph for the iSAM2 check ('' to skip)")
    ap.add_argument("--set", action="append", default=[], dest="overrides",
                    help="GraphConfig override KEY=VALUE for the robust runs (YAML value)")
    ap.add_argument("--tag", default="", help="results go to bench/results/graph-<tag>.json")
    args = ap.parse_args()
    config = load_config(GraphConfig, None, args.overrides)
    out = OUT.with_name(f"graph-{args.tag}.json") if args.tag else OUT
    results = json.loads(out.read_text()) if out.exists() else {}
    results["overrides"] = args.overrides
    results.setdefault("graphs", {})
    for name in args.graph or GRAPHS:
        results["graphs"][name] = bench_graph(name, args.fractions, args.seed, config)
        extra = "".join(f" --set {o}" for o in args.overrides) + (f" --tag {args.tag}" if args.tag else "")
        results["graphs"][name]["command"] = f"python bench/bench_graph.py --graph {name}{extra}"
        save(results, out)  # after every graph: the big ones take many minutes
    if args.incremental:
        results["incremental"] = bench_incremental(args.incremental)
        save(results, out)


def save(results: dict, out: Path) -> None:
    results["machine"] = dict(python=platform.python_version(), processor=platform.processor(),
                              cpus=os.cpu_count())
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(results, indent=2))
    tmp.replace(out)

if __name__ == "__main__":
    main()
