"""Ingest: copy a capture into the workspace at the working frame rate, resumably.

Steps: checksum the source -> find or open this version in the catalog -> select frames at
the working rate -> copy the frames not yet stored (skipping and recording bad ones) ->
mark the version complete and retire the one it replaces.
"""

from __future__ import annotations

import re
import shutil
import time
from dataclasses import dataclass

import numpy as np

from a2s_slam.capture import imageio
from a2s_slam.capture.frame import CaptureSource, Frame
from a2s_slam.capture.resample import select_frames
from a2s_slam.capture.workspace import Workspace
from a2s_slam.config import StrictModel, config_hash, dump
from a2s_slam.errors import A2SError, BadFrameError
from a2s_slam.log import log, progress

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


class IngestConfig(StrictModel):
    fps: float = 10.0  # working rate in frames/s; 0 keeps every source frame
    commit_every: int = 25  # frames per catalog transaction (what a kill can cost to redo)


@dataclass
class IngestResult:
    name: str
    status: str  # ingested | resumed | unchanged
    n_frames: int
    n_bad: int
    seconds: float


def video_name(source: CaptureSource) -> str:
    """Default name: the capture's folder (or .r3d file) name, made safe for a folder name."""
    stem = source.path.stem if source.path.is_file() else source.path.resolve().name
    return re.sub(r"[^A-Za-z0-9._-]+", "_", stem).strip("._-") or "video"


def ingest(ws: Workspace, source: CaptureSource, name: str, config: IngestConfig) -> IngestResult:
    if not NAME_RE.match(name):
        raise A2SError(f"video name {name!r}: use letters, digits, '.', '_' and '-' (it becomes a folder name)")
    t0 = time.time()
    log.info(f"{name}: checksumming {source.format} capture {source.path}")
    checksum = source.checksum()  # what we read
    with ws.writing():
        ws.mark_dead_runs()
        chash = config_hash(config)
        # A version is the source plus what changes the stored frames (the rate), not commit_every.
        version = {"checksum": checksum, "config_hash": config_hash(IngestConfig(fps=config.fps))}
        if (done := ws.video_row(name, "complete", **version)) is not None:
            log.info(f"{name}: already ingested from this source at this rate; nothing to do")
            n = ws.db.execute("SELECT COUNT(*) FROM frames WHERE video_id = ?", (done["id"],)).fetchone()[0]
            return IngestResult(name, "unchanged", n, _count_bad(ws, done["id"]), time.time() - t0)
        row, resumed = _open_version(ws, source, name, version, config)
        run_id = ws.start_run("ingest", name, dump(config), chash, checksum)
        try:
            selected = select_frames(source.timestamps(), config.fps)  # working rate
            n_ok, n_bad = _copy_frames(ws, source, row, selected, config)  # frames not yet stored
            if n_ok == 0:
                raise A2SError(f"{source.path}: none of the {len(selected)} selected frames could be read; "
                               f"see `a2s-status --workspace {ws.path}` for each file and why")
            _complete_version(ws, row)  # retire the version this one replaces
        except BaseException as e:
            status = "interrupted" if isinstance(e, KeyboardInterrupt) else "failed"
            ws.finish_run(run_id, status, str(e) or type(e).__name__)
            raise
        summary = {"frames": n_ok, "bad_frames": n_bad, "source_frames": len(source), "fps": config.fps}
        ws.finish_run(run_id, "done", summary=summary)
    status = "resumed" if resumed else "ingested"
    log.info(f"{name}: {status}, {n_ok} frames ({n_bad} unreadable, skipped) from {len(source)} source frames")
    return IngestResult(name, status, n_ok, n_bad, time.time() - t0)


def _count_bad(ws: Workspace, video_id: int) -> int:
    return ws.db.execute("SELECT COUNT(*) FROM bad_frames WHERE video_id = ?", (video_id,)).fetchone()[0]


def _open_version(ws, source, name, version, config):
    """The catalog row for this (source, config) version of the video: an unfinished one to resume, or new."""
    if (row := ws.video_row(name, "ingesting", **version)) is not None:
        log.info(f"{name}: resuming an unfinished ingest")
        return row, True
    if ws.video_row(name, "complete") is not None:
        log.info(f"{name}: the source or the ingest config changed since the last ingest; ingesting it anew "
                 "(the previous version stays until this one is complete)")
    with ws.transaction() as db:
        vid = db.execute(
            "INSERT INTO videos (name, checksum, config_hash, status, source, format, dir, source_fps, target_fps, "
            "n_source, created) VALUES (?, ?, ?, 'ingesting', ?, ?, '', ?, ?, ?, ?)",
            (name, version["checksum"], version["config_hash"], str(source.path.resolve()), source.format,
             source.fps, config.fps, len(source), time.time())).lastrowid
        db.execute("UPDATE videos SET dir = ? WHERE id = ?", (f"videos/{name}/{vid:05d}", vid))
    return ws.video_row(name, "ingesting", **version), False


def _copy_frames(ws: Workspace, source: CaptureSource, row, selected: np.ndarray, config: IngestConfig):
    """Store every selected frame not yet in the catalog; returns (frames stored, frames skipped)."""
    vid, root = row["id"], row["dir"]
    with ws.transaction() as db:
        db.execute("UPDATE videos SET n_selected = ? WHERE id = ?", (len(selected), vid))
    done = {r[0] for r in ws.db.execute("SELECT idx FROM frames WHERE video_id = ? UNION "
                                        "SELECT idx FROM bad_frames WHERE video_id = ?", (vid, vid))}
    good, bad = [], []

    def flush():  # files first, then their rows: a kill between the two only costs a rewrite
        with ws.transaction() as db:
            db.executemany("INSERT INTO frames VALUES (" + ",".join("?" * 13) + ")", good)
            db.executemany("INSERT INTO bad_frames VALUES (?, ?, ?, ?, ?)", bad)
        good.clear(), bad.clear()

    with progress() as bar:
        task = bar.add_task(f"ingest {row['name']}", total=len(selected), completed=len(done))
        for idx, i in enumerate(selected.tolist()):
            if idx in done:
                continue
            try:
                frame, files = _store_frame(ws, source, i, f"{root}/{{}}/{idx:06d}")
                good.append(ws.frame_row(frame, idx, vid, files))
            except BadFrameError as e:
                src_index = source.meta(i).source_index
                log.warning(f"{row['name']}: skipping frame {idx} (source frame {src_index}): {e}")
                bad.append((vid, idx, src_index, e.file, e.reason))
            if len(good) + len(bad) >= config.commit_every:
                flush()
            bar.advance(task)
        flush()
    n_ok = ws.db.execute("SELECT COUNT(*) FROM frames WHERE video_id = ?", (vid,)).fetchone()[0]
    return n_ok, _count_bad(ws, vid)


def _store_frame(ws: Workspace, source: CaptureSource, i: int, prefix: str) -> tuple[Frame, dict]:
    """Read and check source frame ``i``, write its files; returns the frame and its file names."""
    encoded = source.read_rgb(i)
    frame = Frame(source.meta(i), encoded.decode(), source.read_depth(i), source.read_confidence(i))
    if not np.any(frame.depth > 0):
        raise BadFrameError(encoded.name, "its depth map has no valid pixel")
    files = {"rgb": prefix.format("rgb") + encoded.ext, "depth": prefix.format("depth") + ".depth",
             "conf": None if frame.confidence is None else prefix.format("conf") + ".conf"}
    ws.write_file(files["rgb"], encoded.data)  # the source's own encoding: no re-compression
    ws.write_file(files["depth"], imageio.encode_lzfse(frame.depth))
    if frame.confidence is not None:
        ws.write_file(files["conf"], imageio.encode_lzfse(frame.confidence.astype(np.uint8)))
    return frame, files


def _complete_version(ws: Workspace, row) -> None:
    name = row["name"]
    old = [r["dir"] for r in ws.db.execute("SELECT dir FROM videos WHERE name = ? AND id != ?", (name, row["id"]))]
    with ws.transaction() as db:
        db.execute("UPDATE videos SET status = 'complete', completed = ? WHERE id = ?", (time.time(), row["id"]))
        db.execute("DELETE FROM videos WHERE name = ? AND id != ?", (name, row["id"]))  # frames cascade
    for d in old:  # files of the replaced version go only after the catalog no longer points at them
        shutil.rmtree(ws.path / d, ignore_errors=True)
