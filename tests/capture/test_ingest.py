"""Ingest into a workspace: resampling, re-ingest, changed sources, bad frames, kill and resume, locking."""

from __future__ import annotations

import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support import write_png16

from a2s_slam.capture import open_capture
from a2s_slam.capture.ingest import IngestConfig, ingest
from a2s_slam.capture.resample import select_frames
from a2s_slam.capture.workspace import Workspace
from a2s_slam.cli import workspace_status
from a2s_slam.errors import WorkspaceLockedError

REPO = Path(__file__).resolve().parents[2]


def test_resample_keeps_the_map_to_source_frames():
    np.testing.assert_array_equal(select_frames(np.arange(31) / 30, 10), np.arange(0, 31, 3))
    np.testing.assert_array_equal(select_frames(np.arange(10) / 5, 10), np.arange(10))  # slower source: all kept
    np.testing.assert_array_equal(select_frames(np.arange(10) / 30, 0), np.arange(10))  # 0: every frame
    jitter = np.arange(100) / 30 + np.random.default_rng(0).uniform(-0.005, 0.005, 100)
    sel = select_frames(jitter, 10)
    assert np.all(np.diff(sel) > 0) and np.all(np.abs(np.diff(jitter[sel]) - 0.1) < 0.045)
    shuffled = np.array([0.2, 0.0, 0.1])
    np.testing.assert_array_equal(select_frames(shuffled, 10), [1, 2, 0])  # time order, source indices


def test_ingest_record3d_at_working_rate(record3d_slice, tmp_path):
    ws = Workspace(tmp_path / "ws", create=True)
    result = ingest(ws, open_capture(record3d_slice), "dance", IngestConfig())
    assert result.status == "ingested" and result.n_frames == 10 and result.n_bad == 0
    video = ws.video("dance")
    np.testing.assert_array_equal(video.source_indices, np.arange(0, 30, 3))  # 30 fps -> 10 fps
    np.testing.assert_allclose(video.timestamps, np.arange(0, 30, 3) / 30)
    src = open_capture(record3d_slice)
    stored, original = video.read(4), src.read(12)
    np.testing.assert_array_equal(stored.rgb, original.rgb)  # the JPEG is copied, not re-encoded
    np.testing.assert_array_equal(stored.depth, original.depth)
    np.testing.assert_array_equal(video.read_depth(4), original.depth)  # what odometry reads, without the colour
    np.testing.assert_array_equal(stored.confidence, original.confidence)
    np.testing.assert_array_equal(video.poses("device")[4], original.device_pose)
    assert np.isnan(video.poses("reference")).all()
    # the workspace can move: every path in the catalog is relative
    ws.db.close()
    moved = shutil.move(tmp_path / "ws", tmp_path / "moved")
    np.testing.assert_array_equal(Workspace(moved).video("dance").read(4).depth, original.depth)


def test_reingest_is_a_noop_and_a_changed_source_replaces_the_old(generic_folder, tmp_path):
    ws = Workspace(tmp_path / "ws", create=True)
    first = ingest(ws, open_capture(generic_folder), "g", IngestConfig(fps=0))
    assert (first.status, first.n_frames) == ("ingested", 12)
    old_dir = ws.video_row("g", "complete")["dir"]
    again = ingest(ws, open_capture(generic_folder), "g", IngestConfig(fps=0))
    assert (again.status, again.n_frames) == ("unchanged", 12)
    batching = ingest(ws, open_capture(generic_folder), "g", IngestConfig(fps=0, commit_every=3))
    assert batching.status == "unchanged"  # transaction size does not change what is stored
    assert ws.db.execute("SELECT COUNT(*) FROM runs WHERE stage = 'ingest'").fetchone()[0] == 1
    write_png16(generic_folder / "depth" / "0003.png", np.full((24, 32), 777))  # the user edits one frame
    changed = ingest(ws, open_capture(generic_folder), "g", IngestConfig(fps=0))
    assert changed.status == "ingested"
    assert ws.video("g").read(3).depth[0, 0] == pytest.approx(0.777)
    assert not (ws.path / old_dir).exists()
    assert ws.db.execute("SELECT COUNT(*) FROM videos WHERE name = 'g'").fetchone()[0] == 1
    rate = ingest(ws, open_capture(generic_folder), "g", IngestConfig(fps=10))  # a new rate is a new version
    assert rate.status == "ingested" and rate.n_frames == 4


def test_bad_frames_are_skipped_counted_and_listed(sevenscenes_slice, tmp_path):
    # truncate one colour image and one depth image (copies: the real data stays untouched)
    for name, keep in (("frame-000006.color.jpg", 5000), ("frame-000012.depth.png", 300)):
        data = (sevenscenes_slice / name).read_bytes()
        (sevenscenes_slice / name).unlink()
        (sevenscenes_slice / name).write_bytes(data[:keep])
    ws = Workspace(tmp_path / "ws", create=True)
    result = ingest(ws, open_capture(sevenscenes_slice), "kitchen", IngestConfig(fps=0))
    assert (result.n_frames, result.n_bad) == (28, 2)
    video = ws.video("kitchen")
    assert 6 not in video.source_indices and 12 not in video.source_indices
    status = workspace_status(ws)["videos"][0]
    assert status["frames"] == 28 and status["state"] == "ingested"
    bad = {b["source_index"]: b for b in status["bad_frames"]}
    assert set(bad) == {6, 12}
    assert bad[6]["file"].endswith("frame-000006.color.jpg") and "unreadable image" in bad[6]["reason"]
    assert bad[12]["file"].endswith("frame-000012.depth.png")
    out = subprocess.run([sys.executable, "-m", "a2s_slam.cli_entry", "status", "--workspace", str(ws.path)],
                         capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0 and "frame-000006.color.jpg" in out.stderr + out.stdout


SLOW_INGEST = """
import sys, time
import a2s_slam.capture.workspace as w
real = w.atomic_write
def slow(path, data):
    real(path, data)
    time.sleep(0.05)
w.atomic_write = slow
from a2s_slam.cli import ingest_main
ingest_main(sys.argv[1:])
"""


def _run_slow(args, **kw):
    return subprocess.Popen([sys.executable, "-c", SLOW_INGEST, *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **kw)


def _frames_in_catalog(ws_path: Path) -> int:
    try:
        with sqlite3.connect(ws_path / "catalog.sqlite", timeout=5) as db:
            return db.execute("SELECT COUNT(*) FROM frames").fetchone()[0]
    except sqlite3.OperationalError:  # catalog not created yet
        return 0


def test_killed_ingest_resumes_to_the_same_result(sevenscenes_slice, tmp_path):
    killed, clean = tmp_path / "killed", tmp_path / "clean"
    args = [str(sevenscenes_slice), "--workspace", str(killed), "--fps", "0", "--set", "commit_every=4"]
    proc = _run_slow(args)
    deadline = time.time() + 60
    while _frames_in_catalog(killed) < 8 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_at_kill = _frames_in_catalog(killed)
    assert 8 <= n_at_kill < 30, "the ingest should have been killed part-way"
    partial = workspace_status(Workspace(killed))
    assert partial["videos"][0]["state"] == "partial"
    assert partial["stages"][0]["status"] == "running"  # the dead run, until the next writer looks
    resumed = subprocess.run([sys.executable, "-m", "a2s_slam.cli_entry", "ingest", *args], cwd=REPO,
                             capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert "resuming" in resumed.stdout + resumed.stderr
    ref = Workspace(clean, create=True)
    ingest(ref, open_capture(sevenscenes_slice), "kitchen", IngestConfig(fps=0))
    a, b = Workspace(killed).video("kitchen"), ref.video("kitchen")
    assert len(a) == len(b) == 30
    for k in range(30):
        fa, fb = a.read(k), b.read(k)
        np.testing.assert_array_equal(fa.rgb, fb.rgb)
        np.testing.assert_array_equal(fa.depth, fb.depth)
        np.testing.assert_array_equal(fa.reference_pose, fb.reference_pose)
    leftovers = [p for p in killed.rglob(".*tmp*")]
    assert len(leftovers) <= 1  # at most the one file being written at the kill, never referenced
    statuses = [r["status"] for r in workspace_status(Workspace(killed))["stages"]]
    assert statuses == ["done"]
    runs = [r[0] for r in Workspace(killed).db.execute("SELECT status FROM runs ORDER BY id")]
    assert runs == ["interrupted", "done"]


def test_second_writer_is_refused(generic_folder, tmp_path):
    ws_path = tmp_path / "ws"
    proc = _run_slow([str(generic_folder), "--workspace", str(ws_path), "--fps", "0"])
    deadline = time.time() + 60
    while not (ws_path / "lock").exists() or not (ws_path / "lock").read_text():
        assert time.time() < deadline and proc.poll() is None
        time.sleep(0.02)
    with pytest.raises(WorkspaceLockedError, match="another a2s command is writing") as e:
        with Workspace(ws_path).writing():
            pass
    assert f"pid {proc.pid}" in str(e.value)
    proc.wait(timeout=60)
    assert proc.returncode == 0
    with Workspace(ws_path).writing():  # released when the writer finished
        pass


def test_files_written_as_a_set_keep_the_old_set_when_one_fails(tmp_path, monkeypatch):
    """Workspace.write_files (registration's outputs): a failure while writing (a full disk) leaves
    every old file as it was and no temporary file behind; otherwise all are replaced."""
    ws = Workspace(tmp_path / "ws", create=True)
    with ws.writing():
        ws.write_files({"out/a.txt": b"old a", "out/b.txt": b"old b"})
        real = Path.write_bytes

        def full_disk(self, data):
            if self.name.startswith(".b.txt"):
                raise OSError(28, "No space left on device")
            return real(self, data)
        monkeypatch.setattr(Path, "write_bytes", full_disk)
        with pytest.raises(OSError, match="No space"):
            ws.write_files({"out/a.txt": b"new a", "out/b.txt": b"new b"})
        monkeypatch.undo()
        assert (ws.path / "out/a.txt").read_bytes() == b"old a" and (ws.path / "out/b.txt").read_bytes() == b"old b"
        assert sorted(p.name for p in (ws.path / "out").iterdir()) == ["a.txt", "b.txt"]
        ws.write_files({"out/a.txt": b"new a", "out/b.txt": b"new b"})
        assert (ws.path / "out/b.txt").read_bytes() == b"new b"
