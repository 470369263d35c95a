"""Console scripts of the ground floor: a2s-ingest and a2s-status (one job each)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from a2s_slam.capture import FORMATS, open_capture
from a2s_slam.capture.ingest import IngestConfig, ingest, video_name
from a2s_slam.capture.workspace import Workspace
from a2s_slam.config import load_config
from a2s_slam.errors import A2SError
from a2s_slam.log import console, log_to_file, out, setup_logging


def add_config_args(parser: argparse.ArgumentParser, default_config: str) -> None:
    parser.add_argument("--config", type=Path, metavar="FILE",
                        help=f"YAML config (defaults as in configs/{default_config}); unknown keys are errors")
    parser.add_argument("--set", action="append", default=[], metavar="KEY.SUB=VALUE", dest="overrides",
                        help="override one config value, e.g. --set fps=5 (repeatable; applied after --config)")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debugging detail too")


def run_command(main):
    """Run a console script's body: A2SError -> one clear message and exit status 2; Ctrl-C -> 130."""
    def wrapper(argv=None):
        try:
            return main(argv) or 0
        except A2SError as e:
            console.print(f"[bold red]error:[/] {e}", highlight=False, soft_wrap=True)
            return 2
        except KeyboardInterrupt:
            console.print("[yellow]interrupted[/]: what was finished is kept; run the same command again to resume")
            return 130
    return lambda argv=None: sys.exit(wrapper(argv))


@run_command
def ingest_main(argv=None):
    p = argparse.ArgumentParser(
        prog="a2s-ingest",
        description="Copy RGB-D captures into an a2s workspace at the working frame rate. The format is "
                    "detected from the folder layout (see docs/formats.md). Running it again resumes an "
                    "interrupted ingest; an unchanged source is skipped; a changed one is ingested anew "
                    "and replaces the old version only once it is complete.",
        epilog="examples:\n  a2s-ingest ~/captures/kitchen.r3d --workspace ws\n"
               "  a2s-ingest captures/day01 captures/day02 --workspace ws --fps 10\n"
               "  a2s-ingest rgbd_dataset_freiburg1_xyz --workspace ws --format tum --name fr1-xyz",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sources", nargs="+", type=Path, metavar="SRC", help="capture folder or .r3d file (one or more)")
    p.add_argument("--workspace", "-w", type=Path, required=True, metavar="WS",
                   help="workspace folder (created if new)")
    p.add_argument("--name", help="video name in the workspace (default: the capture's folder name; one SRC only)")
    p.add_argument("--format", choices=list(FORMATS), help="capture format (default: detected)")
    p.add_argument("--fps", type=float, help="working rate in frames/s (default 10; 0 keeps every frame)")
    add_config_args(p, "ingest.yaml")
    args = p.parse_args(argv)
    setup_logging(args.verbose)
    if args.name and len(args.sources) > 1:
        raise A2SError("--name names one video; give a single SRC with it")
    config = load_config(IngestConfig, args.config,
                         args.overrides + ([f"fps={args.fps}"] if args.fps is not None else []))
    ws = Workspace(args.workspace, create=True)
    log_to_file(ws.path / "logs" / "a2s.log")
    for src_path in args.sources:
        source = open_capture(src_path, args.format)
        ingest(ws, source, args.name or video_name(source), config)
    out.print(f"workspace: {ws.path}  (see `a2s-status --workspace {ws.path}`)", soft_wrap=True)


def workspace_status(ws: Workspace) -> dict:
    """Videos (with bad frames and unfinished ingests), stage runs and the last errors, as plain data."""
    videos = []
    for r in ws.db.execute("SELECT * FROM videos ORDER BY id"):
        n = ws.db.execute("SELECT COUNT(*), SUM(device_pose IS NOT NULL), SUM(reference_pose IS NOT NULL) "
                          "FROM frames WHERE video_id = ?", (r["id"],)).fetchone()
        bad = [dict(b) for b in ws.db.execute("SELECT idx, source_index, file, reason FROM bad_frames "
                                              "WHERE video_id = ? ORDER BY idx", (r["id"],))]
        videos.append({"name": r["name"], "state": "ingested" if r["status"] == "complete" else "partial",
                       "format": r["format"], "source": r["source"], "frames": n[0], "selected": r["n_selected"],
                       "source_frames": r["n_source"], "source_fps": r["source_fps"], "fps": r["target_fps"],
                       "device_poses": n[1] or 0, "reference_poses": n[2] or 0, "bad_frames": bad})
    runs = [dict(r) for r in ws.db.execute("SELECT id, stage, target, status, started, seconds, error, summary "
                                          "FROM runs ORDER BY id")]
    last = {}
    for r in runs:
        last[(r["stage"], r["target"])] = r
    stages = [{k: r[k] for k in ("stage", "target", "status", "seconds")} for r in last.values()]
    errors = [{k: r[k] for k in ("id", "stage", "target", "status", "error")} for r in runs if r["error"]][-5:]
    registration = ws.path / "registration" / "videos.json"
    placed = json.loads(registration.read_text()) if registration.is_file() else {}
    current = {n: ws.video_version(n) for n in ws.videos()}
    for v in videos:
        r = placed.get(v["name"])
        v["registration"] = "not run" if r is None else r["state"] + (f": {r['reason']}" if r["reason"] else "")
        if r is not None and r.get("version") != current.get(v["name"]):
            v["registration"] = f"stale ({v['registration']}): re-ingested since; run a2s-register again"
    return {"workspace": str(ws.path.resolve()), "videos": videos, "stages": stages, "last_errors": errors}


@run_command
def status_main(argv=None):
    p = argparse.ArgumentParser(prog="a2s-status", description="Show what a workspace holds: videos, frame "
                                "counts, unreadable frames, unfinished ingests, stages run and the last errors.")
    p.add_argument("--workspace", "-w", type=Path, required=True, metavar="WS")
    p.add_argument("--json", action="store_true", help="print the status as JSON (for scripts)")
    args = p.parse_args(argv)
    status = workspace_status(Workspace(args.workspace))
    if args.json:
        print(json.dumps(status, indent=2))
        return
    from rich.table import Table
    t = Table(title=f"videos in {status['workspace']}")
    for c in ("video", "state", "format", "frames", "bad", "fps (source -> working)", "device poses",
              "reference poses", "registration"):
        t.add_column(c)
    for v in status["videos"]:
        state = v["state"] if v["state"] == "ingested" else "[yellow]partial: run a2s-ingest again[/]"
        t.add_row(v["name"], state, v["format"], f"{v['frames']}/{v['selected'] or '?'}", str(len(v["bad_frames"])),
                  f"{v['source_fps']:.1f} -> {v['fps'] or 'all'}", str(v["device_poses"]), str(v["reference_poses"]),
                  v["registration"].split(":")[0])
    out.print(t)
    if not status["videos"]:
        out.print(f"  no videos yet: a2s-ingest CAPTURE --workspace {args.workspace} adds one", highlight=False)
    for v in status["videos"]:
        if ":" in v["registration"]:
            out.print(f"  {v['name']} {v['registration']}", highlight=False, soft_wrap=True)
        for b in v["bad_frames"][:10]:
            out.print(f"  {v['name']} frame {b['idx']} skipped: {b['file']}: {b['reason']}",
                      highlight=False, soft_wrap=True)
        if len(v["bad_frames"]) > 10:
            out.print(f"  ... and {len(v['bad_frames']) - 10} more (a2s-status --json lists all)")
    s = Table(title="stages (last run of each)")
    for c in ("stage", "target", "status", "seconds"):
        s.add_column(c)
    for r in status["stages"]:
        s.add_row(r["stage"], r["target"] or "", r["status"], f"{r['seconds']:.1f}" if r["seconds"] else "")
    out.print(s)
    for e in status["last_errors"]:
        out.print(f"[red]run {e['id']} {e['stage']} {e['target'] or ''} {e['status']}:[/] {e['error']}",
                  highlight=False, soft_wrap=True)


@run_command
def register_main(argv=None):
    p = argparse.ArgumentParser(
        prog="a2s-register",
        description="Place every ingested video in one gravity-aligned scene frame defined by the walkthrough "
                    "video: per-video odometry (KISS-ICP on depth, or the phone's poses), loop candidates from "
                    "XFeat retrieval and proximity, verification (PnP + ICP), a GTSAM pose graph with GNC "
                    "outlier rejection, floor at z = 0. Run it again after ingesting new videos: odometry, "
                    "features and verified pairs already computed are reused. Videos that cannot be placed are "
                    "reported as unregistered with the reason (docs/registration.md).",
        epilog="examples:\n  a2s-register --workspace ws\n  a2s-register --workspace ws --walkthrough scan "
               "--set loops.min_icp_fitness=0.6",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workspace", "-w", type=Path, required=True, metavar="WS")
    p.add_argument("--walkthrough", help="video that defines the scene frame (default: the last registration's "
                   "walkthrough, else the first ingested)")
    add_config_args(p, "register.yaml")
    args = p.parse_args(argv)
    setup_logging(args.verbose)
    from a2s_slam.pipeline import RegisterConfig, register
    config = load_config(RegisterConfig, args.config, args.overrides)
    if args.walkthrough:  # a video name as typed, not YAML (2026-11-02 would read as a date)
        config = config.model_copy(update={"walkthrough": args.walkthrough})
    ws = Workspace(args.workspace)
    log_to_file(ws.path / "logs" / "a2s.log")
    report = register(ws, config)
    from a2s_slam.viz import record_registration
    recording = record_registration(ws, ws.path / "recordings" / "registration.rrd")
    for name, v in report["videos"].items():
        line = f"{name}: {v['state']}" + (f" ({v['reason']})" if v["reason"] else
                                          f", {v['accepted_loops']} loops accepted, confidence {v['confidence']:.2f}")
        out.print(line, soft_wrap=True, highlight=False)
    e = report["edges"]
    out.print(f"loops: {e['candidates']} candidates, {e['verified']} verified, {e['accepted_loops']} accepted, "
              f"{e['rejected_loops'] - e['inconsistent_loops']} rejected by the pose graph, {e['inconsistent_loops']} "
              f"disagreeing with their video's placement; {report['floor']['note']}", soft_wrap=True)
    out.print(f"results: {ws.path / 'registration'} (report.json, poses/, graph.g2o); rerun recording: "
              f"{recording} (a2s-view {recording})", soft_wrap=True)


@run_command
def evaluate_main(argv=None):
    p = argparse.ArgumentParser(
        prog="a2s-evaluate",
        description="Compare a registered workspace with reference poses: ATE (RMSE of camera positions after "
                    "one rigid alignment of all videos together) and each video's mean translation and rotation "
                    "error. References: the captures' own (e.g. 7-Scenes pose files), or --reference DIR holding "
                    "<video>.txt (TUM) or the synthetic world's <video>/ground_truth.npz.",
        epilog="examples:\n  a2s-evaluate --workspace ws\n"
               "  a2s-evaluate --workspace ws --reference demo-output/captures",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workspace", "-w", type=Path, required=True, metavar="WS")
    p.add_argument("--reference", type=Path, metavar="DIR", help="folder of reference trajectories")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    args = p.parse_args(argv)
    from a2s_slam.evaluate import registration_errors
    result = registration_errors(Workspace(args.workspace), args.reference)
    if args.json:
        print(json.dumps(result, indent=2))
        return
    out.print(f"ATE RMSE {100 * result['ate_rmse_m']:.1f} cm over {result['frames']} frames; our z axis "
              f"{result['up_tilt_deg']:.2f} deg and our z = 0 {100 * result['z_offset_m']:.1f} cm from the reference's")
    for name, v in result["videos"].items():
        out.print(f"  {name}: " + (f"{100 * v['translation_m']:.1f} cm, {v['rotation_deg']:.2f} deg" if v["frames"]
                                   else f"{v['state']} ({v['reason']})"), highlight=False, soft_wrap=True)


@run_command
def view_main(argv=None):
    p = argparse.ArgumentParser(
        prog="a2s-view",
        description="Open a rerun recording: the native viewer where there is a display, else the web viewer "
                    "served on this machine (127.0.0.1 unless --bind says otherwise). With --workspace, first "
                    "(re)write WS/recordings/captures.rrd: every ingested video's camera path and frames.",
        epilog="examples:\n  a2s-view demo-output/workspace/recordings/captures.rrd\n"
               "  a2s-view --workspace ws --no-open\n  a2s-view run.rrd --web --web-port 9090",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recording", nargs="?", type=Path, help="a .rrd file")
    p.add_argument("--workspace", "-w", type=Path, metavar="WS", help="record this workspace's captures first")
    p.add_argument("--no-open", action="store_true", help="only write the recording and say where it is")
    p.add_argument("--web", action="store_true", default=None, help="serve the web viewer even with a display")
    p.add_argument("--bind", default="127.0.0.1", help="address the web viewer listens on (default 127.0.0.1)")
    p.add_argument("--web-port", type=int, default=9090)
    args = p.parse_args(argv)
    setup_logging()
    from a2s_slam import viz
    recording = args.recording
    if args.workspace is not None:
        recording = viz.record_captures(Workspace(args.workspace), args.workspace / "recordings" / "captures.rrd")
        out.print(f"rerun recording: {recording}", soft_wrap=True)
    if recording is None:
        raise A2SError("give a .rrd recording or --workspace WS")
    if not recording.is_file():
        raise A2SError(f"{recording}: no such recording")
    if not args.no_open:
        return viz.open_recording(recording, args.web, args.bind, args.web_port)
