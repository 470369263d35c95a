"""The workspace: a folder a user can move or back up, with an SQLite catalog and files.

Layout::

    WS/catalog.sqlite          videos, frames, bad frames, stage runs
    WS/videos/<name>/<version>/rgb/000000.jpg, depth/000000.depth, conf/000000.conf
    WS/runs/<id>-<stage>/config.yaml   the resolved config of every run
    WS/logs/a2s.log

Every file is written atomically (temporary file, then rename); catalog rows are written
after their files, so a run killed at any moment leaves only complete files and rows, and
running it again finishes the work. A lock file stops two writers; readers need no lock.
All paths stored in the catalog are relative to the workspace, so the folder can move.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import sqlite3
import time
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from a2s_slam.capture import imageio
from a2s_slam.capture.frame import Frame, FrameMeta
from a2s_slam.errors import A2SError, WorkspaceLockedError
from a2s_slam.log import log

SCHEMA = """
CREATE TABLE IF NOT EXISTS videos (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL,
    checksum TEXT NOT NULL,           -- of the source files
    config_hash TEXT NOT NULL,        -- of the ingest config (a new rate is a new version)
    status TEXT NOT NULL,             -- ingesting | complete | superseded
    source TEXT NOT NULL, format TEXT NOT NULL, dir TEXT NOT NULL,
    source_fps REAL, target_fps REAL,
    n_source INTEGER, n_selected INTEGER,
    created REAL, completed REAL,
    UNIQUE (name, checksum, config_hash)
);
CREATE TABLE IF NOT EXISTS frames (
    video_id INTEGER NOT NULL REFERENCES videos(id) ON DELETE CASCADE,
    idx INTEGER NOT NULL,             -- position in the resampled video
    source_index INTEGER NOT NULL, timestamp REAL NOT NULL,
    rgb TEXT NOT NULL, depth TEXT NOT NULL, conf TEXT,
    rgb_hw TEXT NOT NULL, depth_hw TEXT NOT NULL,
    K_rgb TEXT NOT NULL, K_depth TEXT NOT NULL, device_pose TEXT, reference_pose TEXT,
    PRIMARY KEY (video_id, idx)
);
CREATE TABLE IF NOT EXISTS bad_frames (
    video_id INTEGER NOT NULL REFERENCES videos(id) ON DELETE CASCADE,
    idx INTEGER NOT NULL, source_index INTEGER NOT NULL, file TEXT NOT NULL, reason TEXT NOT NULL,
    PRIMARY KEY (video_id, idx)
);
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY,
    stage TEXT NOT NULL, target TEXT, status TEXT NOT NULL,   -- running | done | failed | interrupted
    config_hash TEXT, input_checksum TEXT, config_dir TEXT,
    started REAL, finished REAL, seconds REAL, error TEXT, summary TEXT
);
"""


def version_of(row: sqlite3.Row) -> str:
    """A video's ingested version: the source's checksum and the ingest settings that change the stored
    frames (the rate). Caches and registrations are keyed by it: a video re-ingested at another rate,
    or from a changed source, is another version."""
    return hashlib.sha256(f"{row['checksum']}:{row['config_hash']}".encode()).hexdigest()


def _beside(path: Path) -> Path:
    """The temporary file a new version of ``path`` is written to before it replaces it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return path.with_name(f".{path.name}.tmp{os.getpid()}")


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that a reader (or a crash) sees the old file or the new, never half."""
    tmp = _beside(path)
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def _matrix(text: str | None) -> np.ndarray | None:
    if text is None:
        return None
    a = np.asarray(json.loads(text), dtype=np.float64)
    return a.reshape(4, 4) if a.size == 16 else a.reshape(3, 3)


def _text(m: np.ndarray | None) -> str | None:
    return None if m is None else json.dumps(np.asarray(m, dtype=np.float64).ravel().tolist())


@dataclass
class StoredFrame:
    """A catalog row: where a frame's files are and its metadata."""

    idx: int
    meta: FrameMeta
    rgb: str
    depth: str
    conf: str | None
    depth_hw: tuple[int, int]


class Workspace:
    def __init__(self, path, create: bool = False):
        self.path = Path(path)
        if not (self.path / "catalog.sqlite").is_file():
            if not create:
                raise A2SError(f"{self.path}: not an a2s workspace (no catalog.sqlite); "
                               "create one with: a2s-ingest CAPTURE --workspace " + str(self.path))
            self.path.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(self.path / "catalog.sqlite", timeout=30, isolation_level=None)
        self.db.row_factory = sqlite3.Row
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA foreign_keys=ON")
        self.db.executescript(SCHEMA)
        self._lock_fd: int | None = None

    # --- writers -------------------------------------------------------------------------
    @contextmanager
    def writing(self):
        """Hold the workspace's writer lock; a second writer is refused at once with who holds it."""
        lock = self.path / "lock"
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise WorkspaceLockedError(f"{self.path}: another a2s command is writing to this workspace ({holder}). "
                                       "Wait for it to finish, then run this again.") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}, since {time.strftime('%Y-%m-%d %H:%M:%S')}".encode(), 0)
        self._lock_fd = fd
        try:
            yield self
        finally:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
            self._lock_fd = None

    def _require_lock(self):
        if self._lock_fd is None:
            raise RuntimeError("workspace writes need `with workspace.writing():`")

    @contextmanager
    def transaction(self):
        self._require_lock()
        self.db.execute("BEGIN IMMEDIATE")
        try:
            yield self.db
        except BaseException:
            self.db.execute("ROLLBACK")
            raise
        self.db.execute("COMMIT")

    def write_file(self, rel: str, data: bytes) -> None:
        self._require_lock()
        atomic_write(self.path / rel, data)

    def read_cache(self, rel: str, read, default=None):
        """``read(path)`` of the cache file ``rel``, or ``default`` when it does not exist or cannot be
        read (a truncated file from a full disk, say: it is computed again, with a warning)."""
        path = self.path / rel
        if not path.is_file():
            return default
        try:
            return read(path)
        except Exception as e:  # an unreadable cache is only a miss
            log.warning(f"{path}: unreadable cache ({type(e).__name__}: {e}); computing it again")
            return default

    def write_files(self, files: dict[str, bytes]) -> None:
        """Write several files as one set, in their order: each is written beside its old version
        first, and only when all are written are they renamed over the old ones (a failure while
        writing, a full disk, leaves every old file as it was)."""
        self._require_lock()
        tmp = {}
        try:
            for rel, data in files.items():
                path = self.path / rel
                tmp[path] = _beside(path)
                tmp[path].write_bytes(data)
        except BaseException:
            for t in tmp.values():
                t.unlink(missing_ok=True)
            raise
        for path, t in tmp.items():
            os.replace(t, path)

    # --- runs ----------------------------------------------------------------------------
    def start_run(self, stage: str, target: str | None, config_yaml: str, config_hash: str,
                  input_checksum: str | None) -> int:
        with self.transaction() as db:
            run_id = db.execute("INSERT INTO runs (stage, target, status, config_hash, input_checksum, started) "
                                "VALUES (?, ?, 'running', ?, ?, ?)",
                                (stage, target, config_hash, input_checksum, time.time())).lastrowid
            config_dir = f"runs/{run_id:05d}-{stage}"
            db.execute("UPDATE runs SET config_dir = ? WHERE id = ?", (config_dir, run_id))
        self.write_file(f"{config_dir}/config.yaml", config_yaml.encode())
        return run_id

    def finish_run(self, run_id: int, status: str, error: str | None = None, summary: dict | None = None) -> None:
        now = time.time()
        with self.transaction() as db:
            db.execute("UPDATE runs SET status = ?, finished = ?, seconds = ? - started, error = ?, summary = ? "
                       "WHERE id = ?", (status, now, now, error, json.dumps(summary) if summary else None, run_id))

    def mark_dead_runs(self) -> None:
        """Runs left 'running' by a killed process (we hold the lock, so none is alive) become 'interrupted'."""
        with self.transaction() as db:
            db.execute("UPDATE runs SET status = 'interrupted', error = 'the process stopped before finishing "
                       "(killed or crashed); run the command again to resume' WHERE status = 'running'")

    # --- videos --------------------------------------------------------------------------
    def video_row(self, name: str, status: str | None = None, **match):
        """Newest catalog row of video ``name`` with that status and column values (e.g. checksum=...)."""
        where = {"name": name, **match, **({"status": status} if status else {})}
        q = "SELECT * FROM videos WHERE " + " AND ".join(f"{k} = ?" for k in where)
        return self.db.execute(q + " ORDER BY id DESC LIMIT 1", list(where.values())).fetchone()

    def videos(self) -> list[str]:
        """Names of every video with a complete ingest, in ingest order."""
        rows = self.db.execute("SELECT name FROM videos WHERE status = 'complete' ORDER BY completed, id")
        return [r["name"] for r in rows]

    def video_version(self, name: str) -> str:
        """``StoredVideo.version`` of video ``name`` without reading its frames' metadata."""
        return version_of(self.video_row(name, status="complete"))

    def video(self, name: str) -> StoredVideo:
        row = self.video_row(name, status="complete")
        if row is None:
            known = ", ".join(self.videos()) or "none yet"
            raise A2SError(f"{self.path}: no ingested video named '{name}' (videos: {known})")
        return StoredVideo(self, row)

    def frame_row(self, frame: Frame, idx: int, video_id: int, files: dict[str, str | None]) -> tuple:
        m = frame.meta
        return (video_id, idx, m.source_index, m.timestamp, files["rgb"], files["depth"], files["conf"],
                json.dumps(frame.rgb.shape[:2]), json.dumps(frame.depth.shape), _text(m.K_rgb), _text(m.K_depth),
                _text(m.device_pose), _text(m.reference_pose))


class StoredVideo:
    """An ingested video: its frames' metadata as arrays, and frames read back from disk."""

    def __init__(self, ws: Workspace, row: sqlite3.Row):
        self.ws, self.row = ws, row
        self.name, self.id = row["name"], row["id"]
        rows = ws.db.execute("SELECT * FROM frames WHERE video_id = ? ORDER BY idx", (self.id,)).fetchall()
        self.frames = [StoredFrame(r["idx"], FrameMeta(r["source_index"], r["timestamp"], _matrix(r["K_rgb"]),
                                                       _matrix(r["K_depth"]), _matrix(r["device_pose"]),
                                                       _matrix(r["reference_pose"])),
                                   r["rgb"], r["depth"], r["conf"], tuple(json.loads(r["depth_hw"])))
                       for r in rows]
        self.bad_frames = [dict(r) for r in ws.db.execute(
            "SELECT idx, source_index, file, reason FROM bad_frames WHERE video_id = ? ORDER BY idx", (self.id,))]

    def __len__(self) -> int:
        return len(self.frames)

    @cached_property
    def version(self) -> str:
        """What the stored frames are (``version_of`` its catalog row)."""
        return version_of(self.row)

    @property
    def timestamps(self) -> np.ndarray:
        return np.array([f.meta.timestamp for f in self.frames])

    @property
    def source_indices(self) -> np.ndarray:
        return np.array([f.meta.source_index for f in self.frames], dtype=np.int64)

    def poses(self, kind: str = "device") -> np.ndarray:
        """(N, 4, 4) T_world_cam of every frame ('device' or 'reference'); NaN where a frame has none."""
        out = np.full((len(self.frames), 4, 4), np.nan)
        for k, f in enumerate(self.frames):
            T = f.meta.device_pose if kind == "device" else f.meta.reference_pose
            if T is not None:
                out[k] = T
        return out

    def read(self, k: int) -> Frame:
        """The k-th stored frame, decoded."""
        f = self.frames[k]
        root = self.ws.path
        rgb = imageio.decode_rgb((root / f.rgb).read_bytes(), str(root / f.rgb))
        depth = self.read_depth(k)
        conf = None if f.conf is None else imageio.decode_lzfse((root / f.conf).read_bytes(), str(root / f.conf),
                                                                np.uint8, f.depth_hw)
        return Frame(f.meta, rgb, depth, conf)

    def read_depth(self, k: int) -> np.ndarray:
        """The k-th stored frame's depth alone (odometry needs no colour: decoding it took 60 % of a read)."""
        f = self.frames[k]
        path = self.ws.path / f.depth
        return imageio.decode_lzfse(path.read_bytes(), str(path), np.float32, f.depth_hw)
