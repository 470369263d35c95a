"""Registration of 7-Scenes RedKitchen cut into 4 videos, against its ground truth.

The 500 frames (every 2nd of 0-998) are cut into 4 contiguous videos of 125 source frames
(symlinks; the pose files are read only as reference poses, never by the pipeline), ingested at
10 fps and registered with the default config. Beside it, in the same run, the baseline "odometry
alone": each video's own odometry started at the identity (what the videos give without
registration), evaluated the same way (one rigid alignment of all frames to the ground truth).

    python bench/bench_register.py [--set KEY=VALUE ...] [--tag NAME]
        # writes bench/results/register_7scenes[-NAME].json
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from a2s_slam.capture import open_capture  # noqa: E402
from a2s_slam.capture.ingest import IngestConfig, ingest  # noqa: E402
from a2s_slam.capture.workspace import Workspace  # noqa: E402
from a2s_slam.config import load_config  # noqa: E402
from a2s_slam.evaluate import align, registration_errors  # noqa: E402
from a2s_slam.log import setup_logging  # noqa: E402
from a2s_slam.pipeline import RegisterConfig, register  # noqa: E402
from a2s_slam.registration_store import load_registration  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "7scenes-redkitchen"
WORK = ROOT / "bench" / "work" / "register-7scenes"  # a fresh workspace every run: nothing cached


def cut_videos() -> list[Path]:
    videos = []
    for v in range(4):
        d = WORK / "captures" / f"kitchen{v}"
        d.mkdir(parents=True)
        os.symlink(DATA / "camera-intrinsics.txt", d / "camera-intrinsics.txt")
        for n in range(250 * v, 250 * v + 250, 2):
            for k in ("color.jpg", "depth.png", "pose.txt"):
                os.symlink(DATA / f"frame-{n:06d}.{k}", d / f"frame-{n:06d}.{k}")
        videos.append(d)
    return videos


def odometry_alone(ws: Workspace) -> dict:
    """ATE of the videos' own odometry, each started at the identity, after one rigid alignment."""
    est, ref = [], []
    for name, reg in load_registration(ws).items():
        cache = sorted((ws.path / "registration" / "cache").glob(f"odometry-{name}-*.npz"))[-1]
        est.append(np.load(cache)["T"])
        ref.append(ws.video(name).poses("reference"))
    est, ref = np.concatenate(est), np.concatenate(ref)
    aligned = np.einsum("ij,njk->nik", align(est, ref), est)
    err = np.linalg.norm(aligned[:, :3, 3] - ref[:, :3, 3], axis=1)
    return {"ate_rmse_m": float(np.sqrt((err**2).mean())), "frames": len(err)}


def evo_cross_check(ws: Workspace) -> dict | None:
    """The same ATE computed by the `evo` package (Umeyama alignment of positions, no scale), if installed."""
    try:
        from evo.core import metrics
        from evo.core.trajectory import PosePath3D
    except ImportError:
        return None
    regs = load_registration(ws)
    est = np.concatenate([r.T_world_cam for r in regs.values() if r.state == "registered"])
    ref = np.concatenate([ws.video(n).poses("reference") for n, r in regs.items() if r.state == "registered"])
    ok = np.isfinite(est).all(axis=(1, 2)) & np.isfinite(ref).all(axis=(1, 2))
    ref_path = PosePath3D(poses_se3=list(ref[ok]))
    est_path = PosePath3D(poses_se3=list(est[ok]))
    est_path.align(ref_path)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref_path, est_path))
    return {"ate_rmse_m": float(ape.get_statistic(metrics.StatisticsType.rmse)), "alignment": "umeyama positions"}


def main():
    import argparse
    p = argparse.ArgumentParser()
    p.add_argument("--set", action="append", default=[], dest="overrides", help="register config override")
    p.add_argument("--tag", default="", help="suffix of the result file")
    args = p.parse_args()
    config = load_config(RegisterConfig, None, args.overrides + ["walkthrough=kitchen0"])
    setup_logging()
    shutil.rmtree(WORK, ignore_errors=True)
    ws = Workspace(WORK / "ws", create=True)
    for path in cut_videos():
        ingest(ws, open_capture(path), path.name, IngestConfig())
    t = time.perf_counter()
    report = register(ws, config)
    seconds = time.perf_counter() - t
    ours = registration_errors(ws)
    result = {"overrides": args.overrides, "videos": 4, "frames": report["frames"], "register_s": seconds,
              "frames_per_second": report["frames"] / seconds, "timings_s": report["timings_s"],
              "edges": report["edges"] | {"verification_failures": None}, "ours": ours,
              "odometry_alone": odometry_alone(ws), "evo": evo_cross_check(ws),
              "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    out = ROOT / "bench" / "results" / f"register_7scenes{'-' + args.tag if args.tag else ''}.json"
    out.write_text(json.dumps(result, indent=2))
    print(f"ours: ATE {100 * ours['ate_rmse_m']:.1f} cm; odometry alone: "
          f"{100 * result['odometry_alone']['ate_rmse_m']:.1f} cm; {result['frames_per_second']:.1f} frames/s")
    if result["evo"] is not None:
        print(f"evo cross-check (Umeyama on positions): ATE {100 * result['evo']['ate_rmse_m']:.1f} cm")
    for n, v in ours["videos"].items():
        print(f"  {n}: {100 * v.get('translation_m', float('nan')):.1f} cm, {v.get('rotation_deg', float('nan')):.2f} deg")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
