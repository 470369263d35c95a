"""What the registration benchmarks share: `--set`/`--tag` arguments, a fresh registered workspace, and
where the result goes (`bench/results/<name>[-<tag>].json`)."""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from a2s_slam.capture import open_capture  # noqa: E402
from a2s_slam.capture.ingest import IngestConfig, ingest  # noqa: E402
from a2s_slam.capture.workspace import Workspace  # noqa: E402
from a2s_slam.config import load_config  # noqa: E402
from a2s_slam.log import setup_logging  # noqa: E402
from a2s_slam.pipeline import RegisterConfig, register  # noqa: E402


def register_args(walkthrough: str, parser: argparse.ArgumentParser | None = None):
    """(register config from `--set KEY=VALUE ...` with the walkthrough fixed, the overrides, `--tag`, all
    arguments); ``parser`` may bring a bench's own arguments."""
    p = parser or argparse.ArgumentParser()
    p.add_argument("--set", action="append", default=[], dest="overrides", help="register config override")
    p.add_argument("--tag", default="", help="suffix of the result file")
    args = p.parse_args()
    config = load_config(RegisterConfig, None, args.overrides + [f"walkthrough={walkthrough}"])
    return config, args.overrides, args.tag, args


def register_fresh(work: Path, make_folders: Callable[[], list[Path]],
                   config: RegisterConfig) -> tuple[Workspace, dict, float]:
    """``work`` emptied, the capture folders ``make_folders()`` writes there ingested into a new workspace
    ``work/ws`` and registered: (workspace, report, seconds of registration)."""
    setup_logging()
    shutil.rmtree(work, ignore_errors=True)
    ws = Workspace(work / "ws", create=True)
    for path in make_folders():
        ingest(ws, open_capture(path), path.name, IngestConfig())
    t = time.perf_counter()
    report = register(ws, config)
    return ws, report, time.perf_counter() - t


def result_file(name: str, tag: str) -> Path:
    return ROOT / "bench" / "results" / f"{name}{'-' + tag if tag else ''}.json"
