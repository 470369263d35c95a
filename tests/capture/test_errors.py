"""Bad input stops with a message naming the file and what was expected; nothing earlier is touched."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pydantic import model_validator
from support import write_png16

from a2s_slam.capture import open_capture
from a2s_slam.capture.ingest import IngestConfig, ingest
from a2s_slam.capture.workspace import Workspace
from a2s_slam.config import StrictModel, load_config
from a2s_slam.errors import A2SError, CaptureError, ConfigError

REPO = Path(__file__).resolve().parents[2]


def test_missing_intrinsics_names_the_file(sevenscenes_slice):
    (sevenscenes_slice / "camera-intrinsics.txt").unlink()
    with pytest.raises(CaptureError, match=r"kitchen/camera-intrinsics.txt: missing.*585 0 320"):
        open_capture(sevenscenes_slice)


def test_generic_missing_intrinsics_and_fps(generic_folder):
    (generic_folder / "intrinsics.yaml").write_text("fx: 30\nfy: 30\ncx: 16\n")
    with pytest.raises(CaptureError, match=r"intrinsics.yaml: needs numbers fx, fy, cx, cy"):
        open_capture(generic_folder)
    (generic_folder / "intrinsics.yaml").write_text("fx: 30\nfy: 30\ncx: 16\ncy: 12\n")
    with pytest.raises(CaptureError, match=r"no 'fps' and no timestamps.txt"):
        open_capture(generic_folder)


def test_mismatched_rgb_depth_counts(sevenscenes_slice, generic_folder, record3d_slice):
    (sevenscenes_slice / "frame-000020.depth.png").unlink()
    with pytest.raises(CaptureError, match=r"30 colour images but 29 depth images \(frame-000020"):
        open_capture(sevenscenes_slice)
    (generic_folder / "depth" / "0005.png").unlink()
    with pytest.raises(CaptureError, match=r"12 images in rgb/ but 11 in depth/ \('0005'"):
        open_capture(generic_folder)
    (record3d_slice / "rgbd" / "9.depth").unlink()
    with pytest.raises(CaptureError, match=r"30 .jpg files but 29 .depth files \(frame 9"):
        open_capture(record3d_slice)


def test_empty_and_unknown_layouts(tmp_path):
    (tmp_path / "empty" / "rgb").mkdir(parents=True)
    (tmp_path / "empty" / "depth").mkdir()
    with pytest.raises(CaptureError, match=r"empty/rgb: no .jpg/.png images"):
        open_capture(tmp_path / "empty")
    (tmp_path / "holiday").mkdir()
    (tmp_path / "holiday" / "IMG_0001.HEIC").write_bytes(b"x")
    with pytest.raises(CaptureError, match=r"(?s)holiday: not a capture layout a2s knows.*record3d.*7scenes.*tum"):
        open_capture(tmp_path / "holiday")
    with pytest.raises(CaptureError, match="no such file"):
        open_capture(tmp_path / "nowhere")
    with pytest.raises(CaptureError, match="unknown format 'kinect'"):
        open_capture(tmp_path / "holiday", "kinect")


def test_failed_ingest_leaves_earlier_videos_untouched(generic_folder, tmp_path):
    ws = Workspace(tmp_path / "ws", create=True)
    ingest(ws, open_capture(generic_folder), "g", IngestConfig(fps=0))
    before = ws.video("g").read(2).depth.copy()
    for f in (generic_folder / "depth").iterdir():  # every depth now truncated: the new version fails
        f.write_bytes(f.read_bytes()[:40])
    with pytest.raises(A2SError, match="none of the 12 selected frames could be read"):
        ingest(ws, open_capture(generic_folder), "g", IngestConfig(fps=0))
    np.testing.assert_array_equal(ws.video("g").read(2).depth, before)
    assert len(ws.video("g")) == 12
    assert ws.db.execute("SELECT status FROM runs ORDER BY id DESC").fetchone()[0] == "failed"


def test_frame_with_no_valid_depth_is_skipped(generic_folder, tmp_path):
    write_png16(generic_folder / "depth" / "0002.png", np.zeros((24, 32)))
    ws = Workspace(tmp_path / "ws", create=True)
    r = ingest(ws, open_capture(generic_folder), "g", IngestConfig(fps=0))
    assert (r.n_frames, r.n_bad) == (11, 1)
    assert "no valid pixel" in ws.video("g").bad_frames[0]["reason"]


class Inner(StrictModel):
    voxel: float = 0.05


class Outer(StrictModel):
    fps: float = 10.0
    icp: Inner = Inner()


def test_config_unknown_key_names_key_and_file(tmp_path):
    f = tmp_path / "run.yaml"
    f.write_text("fps: 5\nicp:\n  voxle: 0.02\n")
    with pytest.raises(ConfigError, match=r"run.yaml: unknown key 'icp.voxle' \(known keys here: voxel\)"):
        load_config(Outer, f)
    f.write_text("fps: 5\n")
    assert load_config(Outer, f, ["icp.voxel=0.02"]) == Outer(fps=5, icp=Inner(voxel=0.02))
    with pytest.raises(ConfigError, match=r"--set speed=3: unknown key 'speed'"):
        load_config(Outer, f, ["speed=3"])
    with pytest.raises(ConfigError, match=r"--set lidar.range=3: unknown key 'lidar'"):  # not the file's fault
        load_config(Outer, f, ["lidar.range=3"])
    with pytest.raises(ConfigError, match=r"--set fps=fast: 'fps': Input should be a valid number"):
        load_config(Outer, f, ["fps=fast"])
    with pytest.raises(ConfigError, match="expected KEY.SUB=VALUE"):
        load_config(Outer, None, ["fps"])
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(Outer, tmp_path / "nope.yaml")


class Window(StrictModel):
    past: int = 8
    future: int = 12

    @model_validator(mode="after")
    def _longer_future(self):
        if self.future <= self.past:
            raise ValueError("future must be longer than past")
        return self


class Windowed(StrictModel):
    name: str = "x"
    window: Window = Window()


def test_a_rejected_section_names_everyone_who_set_keys_in_it(tmp_path):
    """A validator of a whole section is blamed on every override in it and the file if it set keys
    there, not on one of them (it was the first override in the section)."""
    f = tmp_path / "run.yaml"
    f.write_text("window:\n  past: 10\n")
    with pytest.raises(ConfigError, match=r"^--set window.future=9, --set window.past=11, .*run.yaml: 'window': "
                                          r"Value error, future must be longer"):
        load_config(Windowed, f, ["window.future=9", "window.past=11", "name=y"])
    f.write_text("name: z\n")  # the file sets nothing in the section: only the override is named
    with pytest.raises(ConfigError, match=r"^--set window.future=3: 'window': Value error"):
        load_config(Windowed, f, ["window.future=3"])
    with pytest.raises(ConfigError, match=r"^--set window.future=9\.5: 'window.future'"):  # a leaf: who set it
        load_config(Windowed, f, ["window.future=9.5"])


def test_shipped_ingest_config_is_the_default():
    assert load_config(IngestConfig, REPO / "configs" / "ingest.yaml") == IngestConfig()


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "a2s_slam.cli_entry", *args], capture_output=True, text=True,
                          cwd=REPO)


def test_cli_errors_are_one_clear_message(tmp_path, generic_folder):
    r = _cli("ingest", str(tmp_path / "holiday"), "--workspace", str(tmp_path / "ws"))
    assert r.returncode == 2 and "error:" in r.stderr and "no such file" in r.stderr and "Traceback" not in r.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("fsp: 3\n")
    r = _cli("ingest", str(generic_folder), "--workspace", str(tmp_path / "ws"), "--config", str(bad))
    assert r.returncode == 2 and "bad.yaml: unknown key 'fsp'" in r.stderr
    r = _cli("status", "--workspace", str(tmp_path / "nothing"))
    assert r.returncode == 2 and "not an a2s workspace" in r.stderr


def test_cli_ingest_saves_the_resolved_config_and_a_log(generic_folder, tmp_path):
    ws = tmp_path / "ws"
    r = _cli("ingest", str(generic_folder), "--workspace", str(ws), "--fps", "15", "--name", "day1")
    assert r.returncode == 0, r.stderr
    config = (ws / "runs" / "00001-ingest" / "config.yaml").read_text()
    assert "fps: 15.0" in config and "commit_every: 25" in config
    assert "day1: ingested, 6 frames" in (ws / "logs" / "a2s.log").read_text()
    import json
    status = json.loads(_cli("status", "--workspace", str(ws), "--json").stdout)
    assert status["videos"][0]["name"] == "day1" and status["videos"][0]["frames"] == 6
    for command in ("ingest", "status"):
        h = _cli(command, "--help")
        assert h.returncode == 0 and "--workspace" in h.stdout
