"""Ingest speed on the real captures, beside the time to merely read the same files.

For each capture: (a) baseline: read every frame's files and decode them with PIL/numpy
(JPEG/PNG decode, lzfse depth decode), nothing written; (b) a2s-ingest of every frame
(--fps 0) into a fresh workspace; (c) the default 10 fps ingest. Both run in the same process,
one after the other, so the ratio is meaningful on a noisy machine.

    python bench/bench_ingest.py            # writes bench/results/ingest.json
"""

from __future__ import annotations

import argparse
import io
import json
import platform
import shutil
import sys
import time
from pathlib import Path

import liblzfse
import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from a2s_slam.capture import open_capture  # noqa: E402
from a2s_slam.capture.ingest import IngestConfig, ingest  # noqa: E402
from a2s_slam.capture.workspace import Workspace  # noqa: E402
from a2s_slam.log import setup_logging  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
WORK = ROOT / "bench" / "work"


def read_record3d_plain(folder: Path) -> int:
    n = len(json.loads((folder / "metadata").read_text())["poses"])
    for i in range(n):
        np.asarray(Image.open(folder / "rgbd" / f"{i}.jpg").convert("RGB"))
        np.frombuffer(liblzfse.decompress((folder / "rgbd" / f"{i}.depth").read_bytes()), np.float32)
        np.frombuffer(liblzfse.decompress((folder / "rgbd" / f"{i}.conf").read_bytes()), np.uint8)
    return n


def read_sevenscenes_plain(folder: Path) -> int:
    frames = sorted(folder.glob("frame-*.color.jpg"))
    for f in frames:
        np.asarray(Image.open(f).convert("RGB"))
        np.asarray(Image.open(io.BytesIO(f.with_name(f.name.replace("color.jpg", "depth.png")).read_bytes())))
        np.loadtxt(f.with_name(f.name.replace("color.jpg", "pose.txt")))
    return len(frames)


def timed(fn):
    t = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - t


def bench(name: str, folder: Path, plain_reader) -> dict:
    n_plain, t_plain = timed(lambda: plain_reader(folder))
    rows = {"capture": name, "source_frames": n_plain, "read_only_s": t_plain, "read_only_fps": n_plain / t_plain}
    for label, fps in (("all_frames", 0.0), ("at_10fps", 10.0)):
        ws_path = WORK / f"{name}-{label}"
        shutil.rmtree(ws_path, ignore_errors=True)
        ws = Workspace(ws_path, create=True)
        result, t = timed(lambda: ingest(ws, open_capture(folder), name, IngestConfig(fps=fps)))
        rows[f"ingest_{label}_frames"] = result.n_frames
        rows[f"ingest_{label}_s"] = t
        rows[f"ingest_{label}_fps"] = result.n_frames / t
        rows[f"ingest_{label}_workspace_mb"] = sum(f.stat().st_size for f in ws_path.rglob("*") if f.is_file()) / 1e6
        ws.db.close()
        shutil.rmtree(ws_path)
    rows["ingest_all_frames_vs_read_only"] = rows["ingest_all_frames_s"] / t_plain
    return rows


def main():
    # no options: the parser is there so that --help explains instead of running (and overwriting results)
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args()
    setup_logging()
    results = {"machine": {"cpus": __import__("os").cpu_count(), "python": platform.python_version()},
               "captures": [bench("record3d-dance", DATA / "record3d-dance", read_record3d_plain),
                            bench("7scenes-redkitchen", DATA / "7scenes-redkitchen", read_sevenscenes_plain)]}
    out = ROOT / "bench" / "results" / "ingest.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2))
    for r in results["captures"]:
        print(f"{r['capture']}: read-only {r['read_only_fps']:.1f} frames/s; ingest (every frame) "
              f"{r['ingest_all_frames_fps']:.1f} frames/s = {r['ingest_all_frames_vs_read_only']:.2f}x the "
              f"read-only time; ingest at 10 fps {r['ingest_at_10fps_frames']} frames in "
              f"{r['ingest_at_10fps_s']:.1f} s")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
