"""The captures recording is a valid rerun file with each video's path and frames; viewers bind locally."""

from __future__ import annotations

import subprocess

from a2s_slam.capture import open_capture
from a2s_slam.capture.ingest import IngestConfig, ingest
from a2s_slam.capture.workspace import Workspace
from a2s_slam.viz import record_captures, view_command


def test_captures_recording_verifies_and_holds_each_video(record3d_slice, tmp_path):
    ws = Workspace(tmp_path / "ws", create=True)
    ingest(ws, open_capture(record3d_slice), "dance", IngestConfig())
    rrd = record_captures(ws, ws.path / "recordings" / "captures.rrd", image_every=3)
    exe = view_command(rrd, web=False)[0]
    assert subprocess.run([exe, "rrd", "verify", str(rrd)], capture_output=True).returncode == 0
    printed = subprocess.run([exe, "rrd", "print", str(rrd)], capture_output=True, text=True).stdout
    for entity in ("world/dance/path", "world/dance/camera", "world/dance/camera/depth", "world/dance/rgb"):
        assert entity in printed


def test_web_viewer_listens_on_localhost_by_default(tmp_path):
    cmd = view_command(tmp_path / "x.rrd", web=True)
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1" and "--serve-web" in cmd
