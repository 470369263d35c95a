"""Ablation of the registration's parts, in the reference's layout: full (localizer + featuremetric
edges), without the localizer, without featuremetric edges, ICP only (both off).

Datasets: ``7scenes`` (RedKitchen cut into 4 videos as bench_register.py does; the first is the
walkthrough) and ``synthetic`` (the demo preset, seed 0: six videos over three days with lighting
changes and moved furniture). One workspace per dataset, ingested once; the variants run one after
another in it, so later ones reuse the earlier ones' odometry, features and verdicts (the timings
say what each computed). Per variant: each placed video's mean rotation (°) and translation (m)
error after one rigid alignment of all frames, their mean over the videos other than the
walkthrough, the ATE, and which videos stayed unregistered.

    python bench/bench_ablation.py --dataset 7scenes|synthetic [--variants a,b,...] [--set KEY=VALUE ...] [--reuse]
        [--rgb-focal F]  # 7scenes: the colour camera's focal length (bench_register.py's: 525; 0: 585 for both)
        [--tag NAME]  # -> bench/results/ablation_<dataset>[-NAME].json
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from a2s_slam.capture import open_capture  # noqa: E402
from a2s_slam.capture.ingest import IngestConfig, ingest  # noqa: E402
from a2s_slam.capture.workspace import Workspace  # noqa: E402
from a2s_slam.config import load_config  # noqa: E402
from a2s_slam.evaluate import registration_errors  # noqa: E402
from a2s_slam.log import setup_logging  # noqa: E402
from a2s_slam.pipeline import RegisterConfig, register  # noqa: E402
from a2s_slam.synth.generate import generate  # noqa: E402
from a2s_slam.synth.presets import get_preset  # noqa: E402
from bench_register import RGB_FOCAL, cut_videos  # noqa: E402

VARIANTS = {"icp-only": ["localizer.enabled=false", "featuremetric.enabled=false"],
            "without-localizer": ["localizer.enabled=false", "featuremetric.enabled=true"],
            "without-featuremetric": ["localizer.enabled=true", "featuremetric.enabled=false"],
            "full": ["localizer.enabled=true", "featuremetric.enabled=true"]}


def prepare(dataset: str, work: Path, rgb_focal: float | None) -> tuple[Workspace, list[str], Path | None]:
    """A fresh workspace with the dataset ingested: (workspace, walkthrough name, reference folder)."""
    shutil.rmtree(work, ignore_errors=True)
    ws = Workspace(work / "ws", create=True)
    if dataset == "7scenes":
        folders, reference = cut_videos(work, rgb_focal), None
    else:
        generate(get_preset("demo"), work / "captures", seed=0)
        folders, reference = sorted(p for p in (work / "captures").iterdir() if p.is_dir()), work / "captures"
    for path in folders:
        ingest(ws, open_capture(path), path.name, IngestConfig())
    return ws, folders[0].name, reference


def run_variant(ws: Workspace, name: str, overrides: list[str], walkthrough: str) -> tuple[dict, float]:
    """Register ``ws`` as variant ``name`` of VARIANTS on top of ``overrides``: (report, seconds)."""
    config = load_config(RegisterConfig, None, overrides + VARIANTS[name] + [f"walkthrough={walkthrough}"])
    t = time.perf_counter()
    report = register(ws, config)
    return report, time.perf_counter() - t


def reuse(dataset: str, work: Path) -> tuple[Workspace, str, Path | None]:
    ws = Workspace(work / "ws")
    return ws, ws.videos()[0], None if dataset == "7scenes" else work / "captures"


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--dataset", choices=["7scenes", "synthetic"], required=True)
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--set", action="append", default=[], dest="overrides")
    p.add_argument("--reuse", action="store_true", help="keep the workspace of an earlier run (and its caches)")
    p.add_argument("--tag", default="", help="results in ablation_<dataset>-<tag>.json")
    p.add_argument("--rgb-focal", type=float, default=RGB_FOCAL,
                   help=f"7scenes: the colour camera's focal length (default {RGB_FOCAL:g}; 0: the depth camera's K)")
    args = p.parse_args()
    setup_logging()
    work = ROOT / "bench" / "work" / f"ablation-{args.dataset}"
    if args.reuse:
        ws, walkthrough, reference = reuse(args.dataset, work)
    else:
        ws, walkthrough, reference = prepare(args.dataset, work, args.rgb_focal)
    # the colour focal length the videos were ingested with (a reused workspace keeps its own)
    focal = float(ws.video(walkthrough).frames[0].meta.K_rgb[0, 0]) if args.dataset == "7scenes" else None
    out = {"dataset": args.dataset, "overrides": args.overrides, "rgb_focal": focal, "variants": {}}
    for name in args.variants.split(","):
        report, seconds = run_variant(ws, name, args.overrides, walkthrough)
        errors = registration_errors(ws, reference)
        placed = {n: v for n, v in errors["videos"].items() if n != walkthrough and "translation_m" in v}
        row = {"set": VARIANTS[name], "ate_rmse_m": errors["ate_rmse_m"],
               "mean_rotation_deg": float(np.mean([v["rotation_deg"] for v in placed.values()])) if placed else None,
               "mean_translation_m": float(np.mean([v["translation_m"] for v in placed.values()])) if placed else None,
               "registered": sum(v["state"] == "registered" for v in report["videos"].values()),
               "videos": len(report["videos"]), "per_video": errors["videos"],
               "unregistered": {n: v["reason"] for n, v in report["videos"].items() if v["state"] != "registered"},
               "edges": report["edges"] | {"verification_failures": None}, "localizer": report.get("localizer"),
               "seconds": seconds, "timings_s": report["timings_s"]}
        out["variants"][name] = row
        path = ROOT / "bench" / "results" / f"ablation_{args.dataset}{'-' + args.tag if args.tag else ''}.json"
        path.write_text(json.dumps(out, indent=1))  # after every variant: an interrupted run keeps what it has
        placed_errors = (f"rotation {row['mean_rotation_deg']:.2f} deg, translation "
                         f"{100 * row['mean_translation_m']:.1f} cm" if placed else "no other video placed")
        print(f"{name}: {placed_errors}, ATE {100 * row['ate_rmse_m']:.1f} cm, "
              f"{row['registered']}/{row['videos']} registered, {seconds:.0f} s", flush=True)
    print("wrote", path)


if __name__ == "__main__":
    main()
