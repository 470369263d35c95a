"""Robustness of the placement (issue #5, Show 3): a video of a later day under a strong change of
light with a chair moved, and a video of another room, each registered against the demo world's
walkthrough. Goal: the first placed within 1° and 3 cm by the full pipeline (localizer and
featuremetric edges), the second reported unregistered.

The world (a2s_slam.synth.extra_videos): the demo preset's walkthrough, seed 0 (the one `make demo`
makes), and two agent videos of the demo's size:
  50_night_chair  day 4: chair_1 moved 0.76 m and turned 46°, lit at night by a dim warm lamp alone
  51_other_room   another room of the same size: the plan mirrored, other colours, other walls and
                  floor, under a day light drawn from the seed
Each variant (bench_ablation.py's: ``full`` and ``icp-only`` by default) registers the three videos
from the same workspace, one after another, so later variants reuse the earlier ones' odometry,
features and verdicts. Per variant: each video's state and reason; the night video's mean rotation
and translation error after one rigid alignment of it and the walkthrough to the truth, and its
loops; the other room's loops if it was (wrongly) placed. Also how much darker the night video is
and how often the moved chair is in view.

    python bench/bench_robustness.py [--variants full,icp-only] [--set KEY=VALUE ...] [--reuse] [--tag NAME]
        [--preset tiny]  # a quick check of this script on small videos (default demo)
        # -> bench/results/robustness[-NAME].json
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from bench_ablation import VARIANTS, run_variant  # noqa: E402

from a2s_slam.capture import open_capture  # noqa: E402
from a2s_slam.capture.ingest import IngestConfig, ingest  # noqa: E402
from a2s_slam.capture.workspace import Workspace  # noqa: E402
from a2s_slam.evaluate import registration_errors  # noqa: E402
from a2s_slam.log import setup_logging  # noqa: E402
from a2s_slam.synth import home  # noqa: E402
from a2s_slam.synth.extra_videos import OTHER_ROOM_SEED, moved, night_light, other_room, write_extra_video  # noqa: E402
from a2s_slam.synth.generate import generate  # noqa: E402
from a2s_slam.synth.presets import get_preset  # noqa: E402

WORK = ROOT / "bench" / "work" / "robustness"
WALKTHROUGH, NIGHT, OTHER = "00_walkthrough", "50_night_chair", "51_other_room"
CHAIR, CHAIR_MOVE = "chair_1", (-0.7, -0.3, 0.8)  # m, m, rad


def prepare(work: Path, preset_name: str) -> Workspace:
    """A fresh workspace with the walkthrough and the two extra videos generated and ingested."""
    shutil.rmtree(work, ignore_errors=True)
    captures, preset = work / "captures", get_preset(preset_name)
    generate(preset, captures, seed=0, progress=True, only=[WALKTHROUGH])
    base = home.base_layout()
    write_extra_video(captures, preset, 0, NIGHT, 50, preset.days + 1, moved(base, CHAIR, *CHAIR_MOVE),
                      night_light(), progress=True)
    write_extra_video(captures, preset, 0, OTHER, 51, preset.days + 1, other_room(base), room_seed=OTHER_ROOM_SEED,
                      progress=True)
    ws = Workspace(work / "ws", create=True)
    for name in (WALKTHROUGH, NIGHT, OTHER):
        ingest(ws, open_capture(captures / name), name, IngestConfig())
    return ws


def scene_facts(captures: Path) -> dict:
    """How dark the night video is against the walkthrough (mean 8-bit RGB over every 10th frame) and
    in what share of its frames the moved chair covers at least 1 % of the depth pixels."""
    def mean_rgb(name):
        src = open_capture(captures / name)
        return np.mean([src.read_rgb(i).decode().reshape(-1, 3).mean(0) for i in range(0, len(src), 10)], axis=0)
    walk, night = mean_rgb(WALKTHROUGH), mean_rgb(NIGHT)
    gt = np.load(captures / NIGHT / "ground_truth.npz")
    chair_id = list(gt["instance_names"]).index(CHAIR)
    share = (gt["instance_ids"] == chair_id).mean(axis=(1, 2))
    return {"walkthrough_mean_rgb": walk.round(1).tolist(), "night_mean_rgb": night.round(1).tolist(),
            "night_over_walkthrough": (night / walk).round(3).tolist(),
            "chair_move_m": float(np.hypot(*CHAIR_MOVE[:2])), "chair_turn_deg": float(np.degrees(CHAIR_MOVE[2])),
            "chair_in_view_frames": float((share >= 0.01).mean()), "chair_pixels_when_in_view": float(
                share[share >= 0.01].mean()) if (share >= 0.01).any() else 0.0}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--variants", default="full,icp-only")
    p.add_argument("--set", action="append", default=[], dest="overrides")
    p.add_argument("--reuse", action="store_true", help="keep the workspace of an earlier run (and its caches)")
    p.add_argument("--tag", default="", help="results in robustness-<tag>.json")
    p.add_argument("--preset", default="demo", help="the world's size (tiny: a quick check of this script)")
    args = p.parse_args()
    setup_logging()
    ws = Workspace(WORK / "ws") if args.reuse else prepare(WORK, args.preset)
    captures = WORK / "captures"
    out = {"preset": args.preset, "overrides": args.overrides, "scene": scene_facts(captures), "variants": {}}
    path = ROOT / "bench" / "results" / f"robustness{'-' + args.tag if args.tag else ''}.json"
    for name in args.variants.split(","):
        report, seconds = run_variant(ws, name, args.overrides, WALKTHROUGH)
        videos = report["videos"]
        # the walkthrough's and the night video's errors after one rigid alignment of the two to the truth
        # (the other room left out, whatever its state)
        errors = registration_errors(ws, captures, [WALKTHROUGH, NIGHT])["videos"] \
            if videos[NIGHT]["state"] == "registered" else None
        night_ok = errors is not None and errors[NIGHT]["rotation_deg"] <= 1.0 \
            and errors[NIGHT]["translation_m"] <= 0.03
        row = {"set": VARIANTS[name], "videos": videos, "errors": errors, "edges": report["edges"],
               "localizer": report.get("localizer"), "seconds": seconds, "timings_s": report["timings_s"],
               "night_within_goal": night_ok, "other_room_unregistered": videos[OTHER]["state"] != "registered"}
        out["variants"][name] = row
        path.write_text(json.dumps(out, indent=1))  # after every variant: an interrupted run keeps what it has
        night = (f"{errors[NIGHT]['rotation_deg']:.2f} deg / {100 * errors[NIGHT]['translation_m']:.1f} cm"
                 if errors else f"unregistered ({videos[NIGHT]['reason']})")
        print(f"{name}: {NIGHT} {night} ({'within' if night_ok else 'NOT within'} 1 deg / 3 cm), "
              f"{OTHER} {videos[OTHER]['state']} ({videos[OTHER]['reason'] or 'placed'}), {seconds:.0f} s", flush=True)
    print("wrote", path)


if __name__ == "__main__":
    main()
