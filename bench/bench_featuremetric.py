"""Featuremetric refinement against point-to-plane ICP on real 7-Scenes pairs (RedKitchen).

Pairs (i, i + gap) with gap 10, 20 and 40 frames (0.33-1.33 s), i = 0, 100, ..., 900; each pair's
reference relative pose (the dataset's KinectFusion poses) perturbed by a random rotation and
translation of fixed size (2 directions per size, seeded), then refined by (a) featuremetric LM on
XFeat's dense maps (a2s_slam.featuremetric, default config) and (b) the baseline: coarse-to-fine
point-to-plane ICP at 4, 2 and 1 cm voxels (correspondences within twice the voxel), as the loop
verification does. Both from the same start, in this process, so the time ratio is meaningful on a
noisy machine. Also the normalised error e^T Λ e of the featuremetric information (its mean would be
6 if the information were calibrated; the reference's own error inflates it).

    python bench/bench_featuremetric.py          # -> bench/results/featuremetric.json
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
from a2s_slam.capture import open_capture  # noqa: E402
from a2s_slam.featuremetric import FeaturemetricConfig, dense_features, refine  # noqa: E402
from a2s_slam.geometry import pose_difference  # noqa: E402
from a2s_slam.pointcloud import icp_pyramid, points_from_depth, refine_icp  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "7scenes-redkitchen"
OUT = ROOT / "bench" / "results" / "featuremetric.json"
GAPS = [10, 20, 40]
STARTS = list(range(0, 1000, 100))
SIZES = [(0.02, 1.0), (0.05, 3.0)]  # (m, deg) of the perturbation
VOXELS = [0.04, 0.02, 0.01]


def load(source, k: int):
    """RGB, depth (m) and reference pose of frame number ``k``, through the 7-Scenes capture adapter."""
    i = source.ids.index(k)
    return source.read_rgb(i).decode(), source.read_depth(i), source.meta(i).reference_pose


def main() -> None:
    # no options: the parser is there so that --help explains instead of running (and overwriting results)
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args()
    source = open_capture(DATA)
    K, K_depth = source.meta(0).K_rgb, source.meta(0).K_depth
    config = FeaturemetricConfig()
    rng = np.random.default_rng(0)
    cache: dict[int, tuple] = {}

    def frame(k):
        if k not in cache:
            rgb, depth, T = load(source, k)
            points = points_from_depth(depth, K_depth, 2, 0.1, 5.0)
            cache[k] = (depth, T, dense_features(rgb, config), icp_pyramid(points, VOXELS))
        return cache[k]

    runs = []
    for gap in GAPS:
        for i in STARTS:
            j = i + gap
            if j not in source.ids:
                continue
            (depth_i, T_wi, fi, pyr_i), (_, T_wj, fj, pyr_j) = frame(i), frame(j)
            T_true = np.linalg.inv(T_wi) @ T_wj
            for size_m, size_deg in SIZES:
                for _ in range(2):
                    w, v = rng.normal(size=3), rng.normal(size=3)
                    xi = np.r_[w / np.linalg.norm(w) * np.radians(size_deg), v / np.linalg.norm(v) * size_m]
                    start = T_true @ gtsam.Pose3.Expmap(xi).matrix()
                    t = time.perf_counter()
                    res = refine(fi, fj, depth_i, K, K, start, config, K_depth)
                    t_fm = time.perf_counter() - t
                    t = time.perf_counter()
                    T_icp = refine_icp(pyr_i, pyr_j, start, VOXELS, "point_to_plane")
                    t_icp = time.perf_counter() - t
                    e = gtsam.Pose3.Logmap(gtsam.Pose3(np.linalg.inv(T_true) @ res.T_ij))
                    runs.append(dict(i=i, j=j, gap=gap, size_m=size_m, size_deg=size_deg,
                                     featuremetric=pose_difference(T_true, res.T_ij),
                                     icp=pose_difference(T_true, T_icp),
                                     converged=res.converged, iterations=res.iterations,
                                     inlier_share=res.inliers / max(res.points, 1),
                                     normalised_error=float(e @ res.information @ e),
                                     seconds_featuremetric=t_fm, seconds_icp=t_icp))
                    r = runs[-1]
                    print(f"{i:4d}->{j:4d} start {100 * size_m:.0f} cm/{size_deg:.0f} deg: featuremetric "
                          f"{100 * r['featuremetric'][0]:.2f} cm {r['featuremetric'][1]:.2f} deg ({t_fm:.1f} s), "
                          f"ICP {100 * r['icp'][0]:.2f} cm {r['icp'][1]:.2f} deg ({t_icp:.1f} s)", flush=True)
    summary = {}
    for gap in GAPS + ["all"]:
        for size_m, size_deg in SIZES:
            sel = [r for r in runs if (gap == "all" or r["gap"] == gap) and r["size_m"] == size_m]
            if not sel:
                continue
            row = {"runs": len(sel)}
            for method in ("featuremetric", "icp"):
                t = np.array([r[method][0] for r in sel])
                a = np.array([r[method][1] for r in sel])
                row[method] = dict(median_cm=float(100 * np.median(t)), median_deg=float(np.median(a)),
                                   within_1cm_05deg=float(np.mean((t < 0.01) & (a < 0.5))))
            row["time_ratio_featuremetric_over_icp"] = float(sum(r["seconds_featuremetric"] for r in sel)
                                                             / sum(r["seconds_icp"] for r in sel))
            row["median_normalised_error"] = float(np.median([r["normalised_error"] for r in sel]))
            summary[f"gap {gap}, start {100 * size_m:.0f} cm / {size_deg:.0f} deg"] = row
    for k, row in summary.items():
        f, c = row["featuremetric"], row["icp"]
        print(f"{k}: featuremetric {f['median_cm']:.2f} cm {f['median_deg']:.2f} deg "
              f"({100 * f['within_1cm_05deg']:.0f} % within 1 cm and 0.5 deg); ICP {c['median_cm']:.2f} cm "
              f"{c['median_deg']:.2f} deg ({100 * c['within_1cm_05deg']:.0f} %); time ratio "
              f"{row['time_ratio_featuremetric_over_icp']:.2f}; median e'Le {row['median_normalised_error']:.1f}")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(dict(command="python bench/bench_featuremetric.py", config=config.model_dump(),
                                   summary=summary, runs=runs,
                                   machine=dict(python=platform.python_version(), cpus=os.cpu_count())), indent=2))


if __name__ == "__main__":
    main()
