"""Scale: the synthetic `month` preset (walkthrough + 26 videos over 9 days), registered incrementally
and in one batch, side by side.

    python bench/bench_register_month.py [--captures DIR] [--tag T]   # writes bench/results/register_month[-T].json

Steps, each in its own process so that its time and peak memory are its own:
  1. `first25`:     ingest the walkthrough and the first 25 videos into workspace A and register them;
  2. `incremental`: ingest the 26th video into A and register again (the 25 videos' odometry,
                    features and verdicts come from A's cache): the time to add one video;
  3. `batch`:       ingest all 27 folders into a fresh workspace B and register them in one go.
Then both results are scored against the ground truth, and compared with each other.
The captures are generated with `a2s-synth --preset month` when DIR does not hold them (about 11 min).
Each step's result is kept in bench/work/month/<step>.json; `--stages batch` reruns that step alone
(from a fresh workspace B) and takes the others' results from there, and the comparison from the
workspaces A and B as they are.
"""

from __future__ import annotations

import json
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
WORK = ROOT / "bench" / "work" / "month"
STAGES = ("first25", "incremental", "batch")


def folders(captures: Path) -> list[Path]:
    return sorted(p for p in captures.iterdir() if (p / "ground_truth.npz").is_file())


def stage(name: str, captures: Path) -> dict:
    """One step, in this process: ingest what the step needs, register, report time and memory."""
    from a2s_slam.capture import open_capture
    from a2s_slam.capture.ingest import IngestConfig, ingest
    from a2s_slam.capture.workspace import Workspace
    from a2s_slam.log import setup_logging
    from a2s_slam.pipeline import RegisterConfig, register

    setup_logging()
    videos = folders(captures)
    ws_dir = WORK / ("batch" if name == "batch" else "incremental")
    todo = {"first25": videos[:-1], "incremental": videos[-1:], "batch": videos}[name]
    ws = Workspace(ws_dir, create=not ws_dir.exists())
    t = time.perf_counter()
    for path in todo:
        ingest(ws, open_capture(path), path.name, IngestConfig())
    ingest_s = time.perf_counter() - t
    t = time.perf_counter()
    report = register(ws, RegisterConfig())
    return {"stage": name, "videos": len(ws.videos()), "frames": report["frames"], "ingest_s": ingest_s,
            "register_s": time.perf_counter() - t, "timings_s": report["timings_s"], "edges": report["edges"],
            "registered": sum(v["state"] == "registered" for v in report["videos"].values()),
            "unregistered": {n: v["reason"] for n, v in report["videos"].items() if v["state"] != "registered"},
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def compare(captures: Path) -> dict:
    from a2s_slam.capture.workspace import Workspace
    from a2s_slam.evaluate import registration_errors
    from a2s_slam.registration_store import load_registration

    a, b = Workspace(WORK / "incremental"), Workspace(WORK / "batch")
    ra, rb = load_registration(a), load_registration(b)
    diffs = [np.abs(ra[n].T_world_cam[:, :3, 3] - rb[n].T_world_cam[:, :3, 3]).max() for n in ra
             if ra[n].state == rb[n].state == "registered"]
    ea, eb = registration_errors(a, captures), registration_errors(b, captures)
    return {"incremental_ate_m": ea["ate_rmse_m"], "batch_ate_m": eb["ate_rmse_m"],
            "same_states": all(ra[n].state == rb[n].state for n in ra),
            "max_position_difference_m": float(max(diffs)) if diffs else None,
            "per_video_incremental": {n: v.get("translation_m") for n, v in ea["videos"].items()}}


def main():
    import argparse
    p = argparse.ArgumentParser()
    p.add_argument("--captures", type=Path, default=WORK / "captures")
    p.add_argument("--tag", default="", help="suffix of the result file")
    p.add_argument("--stage", help=argparse.SUPPRESS)
    p.add_argument("--stages", default=",".join(STAGES), help="the steps to run (first25 also reruns incremental: "
                   "it starts workspace A again)")
    args = p.parse_args()
    wanted = set(args.stages.split(","))
    if wanted - set(STAGES):
        p.error(f"--stages: unknown step(s) {', '.join(sorted(wanted - set(STAGES)))}; choose from {', '.join(STAGES)}")
    if args.stage:
        print("RESULT " + json.dumps(stage(args.stage, args.captures)))
        return
    if not args.captures.is_dir() or len(folders(args.captures)) != 27:
        t = time.perf_counter()
        subprocess.run([str(ROOT / ".venv" / "bin" / "a2s-synth"), "--preset", "month", "--out", str(args.captures),
                        "--quiet"], check=True)
        print(f"generated the month preset in {time.perf_counter() - t:.0f} s")
    run = [n for n in STAGES if n in wanted or (n == "incremental" and "first25" in wanted)]
    for name, workspace in (("first25", "incremental"), ("batch", "batch")):
        if name in run:
            shutil.rmtree(WORK / workspace, ignore_errors=True)
    result = {"captures": str(args.captures), "stages": {}, "rerun": run}
    for name in STAGES:
        kept = WORK / f"{name}.json"
        if name not in run:
            # a step run before its result was kept: its workspace is compared, its time is unknown here
            result["stages"][name] = json.loads(kept.read_text()) if kept.is_file() else None
            print(f"{name}: not rerun" + ("" if kept.is_file()
                                          else f" and no {kept.name}: its time is not in this result"))
            continue
        out = subprocess.run([sys.executable, __file__, "--stage", name, "--captures", str(args.captures)],
                             check=True, capture_output=True, text=True).stdout
        result["stages"][name] = json.loads(next(ln for ln in out.splitlines() if ln.startswith("RESULT "))[7:])
        kept.write_text(json.dumps(result["stages"][name], indent=2))
        s = result["stages"][name]
        print(f"{name}: {s['videos']} videos, {s['frames']} frames, registered {s['registered']}, "
              f"register {s['register_s']:.0f} s, peak {s['peak_rss_mb']:.0f} MiB", flush=True)
    result["comparison"] = compare(args.captures)
    st = result["stages"]
    timed = st["incremental"] is not None and st["batch"] is not None
    result["incremental_over_batch_time"] = (st["incremental"]["register_s"] / st["batch"]["register_s"]
                                             if timed else None)
    name = ("register_month" + ("" if len(run) == len(STAGES) else "-rerun-" + "-".join(run))
            + (f"-{args.tag}" if args.tag else ""))
    out = ROOT / "bench" / "results" / f"{name}.json"
    out.write_text(json.dumps(result, indent=2))
    c = result["comparison"]
    if timed:
        print(f"adding the 26th video: {st['incremental']['register_s']:.0f} s incrementally, "
              f"{st['batch']['register_s']:.0f} s in a batch of all ({result['incremental_over_batch_time']:.2f}x)")
    print(f"ATE incremental {100 * c['incremental_ate_m']:.1f} cm, batch {100 * c['batch_ate_m']:.1f} cm; "
          f"same states {c['same_states']}; largest position difference "
          f"{100 * (c['max_position_difference_m'] or 0):.2f} cm")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
