"""Rerun recordings of a workspace, and opening them (native viewer, or web viewer on localhost)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import rerun as rr

from a2s_slam.capture.workspace import Workspace
from a2s_slam.log import log, progress

PALETTE = np.array([[230, 25, 75], [60, 180, 75], [0, 130, 200], [245, 130, 48], [145, 30, 180], [70, 240, 240],
                    [240, 50, 230], [210, 245, 60], [0, 128, 128], [170, 110, 40]], dtype=np.uint8)


def record_captures(ws: Workspace, out: Path, image_every: int = 5) -> Path:
    """Each ingested video's camera path (device poses, else reference poses) with its frames on a
    ``time`` timeline. Before registration every video is in its own frame: that is what this shows."""
    rec = rr.RecordingStream("a2s", recording_id=f"captures-{ws.path.resolve()}")
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    with progress() as bar:
        task = bar.add_task("recording captures", total=len(ws.videos()))
        for k, name in enumerate(ws.videos()):
            video = ws.video(name)
            kind = "device" if np.isfinite(video.poses("device")).all(axis=(1, 2)).any() else "reference"
            poses = video.poses(kind)
            ok = np.isfinite(poses).all(axis=(1, 2))
            color = PALETTE[k % len(PALETTE)]
            base = f"world/{name}"
            if ok.any():
                rec.log(f"{base}/path", rr.LineStrips3D([poses[ok, :3, 3]], colors=[color]), static=True)
                rec.log(f"{base}/about", rr.TextDocument(f"{kind} poses of {name}, in its own frame"), static=True)
            for i in range(0, len(video), image_every):
                frame = video.read(i)
                rec.set_time("time", duration=frame.timestamp)
                if ok[i]:
                    T = poses[i]
                    rec.log(f"{base}/camera", _transform(T))
                rec.log(f"{base}/camera/depth", _pinhole(frame.K_depth, frame.depth.shape, 0.2))
                rec.log(f"{base}/camera/depth", rr.DepthImage(frame.depth, meter=1.0))
                rec.log(f"{base}/rgb", rr.Image(frame.rgb).compress(jpeg_quality=80))
            bar.advance(task)
    return _save(rec, out)


EDGE_COLORS = {"odometry": [150, 150, 150], "loop": [40, 200, 60], "featuremetric": [40, 120, 230],
               "rejected": [230, 30, 30]}


def _edge_group(kind: str) -> str:
    """The recording's group of a graph edge kind ("loop-icp", "odometry-kiss-icp", "...-rejected")."""
    return ("rejected" if kind.endswith("-rejected") else "odometry" if kind.startswith("odometry")
            else "featuremetric" if kind.startswith("loop-featuremetric") else "loop")


def record_registration(ws: Workspace, out: Path, points_every: int = 8) -> Path:
    """The registered scene: keyframe point clouds and camera frusta, every video's trajectory in its
    colour, the pose graph's edges by type (odometry grey, accepted ICP loops green, accepted
    featuremetric edges blue, rejected loops red),
    and each video's frames over its ``time`` timeline."""
    from a2s_slam.graph import PoseGraph
    from a2s_slam.pointcloud import points_from_depth
    from a2s_slam.registration_store import graph_files, load_registration

    regs = load_registration(ws)
    g2o, keys = graph_files(ws)
    graph = PoseGraph.from_g2o(g2o)
    rec = rr.RecordingStream("a2s", recording_id=f"registration-{ws.path.resolve()}")
    rec.log("scene", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for kind in EDGE_COLORS:
        segments = [[graph.initial[e.i][:3, 3], graph.initial[e.j][:3, 3]] for e in graph.edges.values()
                    if _edge_group(e.kind) == kind]
        if segments:
            rec.log(f"scene/graph/{kind}", rr.LineStrips3D(segments, colors=[EDGE_COLORS[kind]]), static=True)
    with progress() as bar:
        task = bar.add_task("recording registration", total=len(regs))
        for n, (name, reg) in enumerate(regs.items()):
            base, color = f"scene/videos/{name}", PALETTE[n % len(PALETTE)]
            rec.log(f"{base}/state", rr.TextDocument(f"{reg.state} {reg.reason}".strip()), static=True)
            if reg.state != "registered":
                bar.advance(task)
                continue
            video = ws.video(name)
            ok = np.isfinite(reg.T_world_cam).all(axis=(1, 2))
            rec.log(f"{base}/trajectory", rr.LineStrips3D([reg.T_world_cam[ok, :3, 3]], colors=[color]), static=True)
            for k in reg.keyframes.tolist():
                frame = video.read(k)
                points_cam = points_from_depth(frame.depth, frame.K_depth, points_every, 0.1, 5.0)
                # camera-frame points under the keyframe's transform: rerun places them in the scene
                rec.log(f"{base}/keyframes/{k}", _transform(reg.T_world_cam[k]), static=True)
                rec.log(f"{base}/keyframes/{k}/points", rr.Points3D(points_cam, colors=color, radii=0.005),
                        static=True)
                rec.log(f"{base}/keyframes/{k}/cam", _pinhole(frame.K_depth, frame.depth.shape, 0.1, color=color),
                        static=True)
            for k in np.flatnonzero(ok)[::5].tolist():
                frame = video.read(k)
                rec.set_time("time", duration=frame.timestamp)
                rec.log(f"{base}/camera", _transform(reg.T_world_cam[k]))
                rec.log(f"{base}/camera/image", _pinhole(frame.K_rgb, frame.rgb.shape[:2], 0.2))
                rec.log(f"{base}/camera/image", rr.Image(frame.rgb).compress(jpeg_quality=75))
            bar.advance(task)
    return _save(rec, out)


def _transform(T: np.ndarray) -> rr.Transform3D:
    """A T_world_cam (or any parent-from-child pose) as rerun's transform of a child entity."""
    return rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3])


def _pinhole(K: np.ndarray, shape_hw, image_plane_distance: float, **kw) -> rr.Pinhole:
    """A camera with OpenCV axes (x right, y down, z forward) for an image of ``shape_hw``."""
    return rr.Pinhole(image_from_camera=K, resolution=[shape_hw[1], shape_hw[0]], camera_xyz=rr.ViewCoordinates.RDF,
                      image_plane_distance=image_plane_distance, **kw)


def _save(rec: rr.RecordingStream, out: Path) -> Path:
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    rec.save(str(tmp))
    rec.flush()
    rec.disconnect()
    os.replace(tmp, out)
    return out


def has_display() -> bool:
    return sys.platform == "darwin" or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def view_command(recording: Path, web: bool, bind: str = "127.0.0.1", web_port: int = 9090,
                 grpc_port: int = 9876) -> list[str]:
    """The rerun command that shows ``recording``: the native viewer, or the web viewer served on ``bind``."""
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if not web:
        return [exe, str(recording)]
    return [exe, str(recording), "--serve-web", "--bind", bind, "--web-viewer-port", str(web_port),
            "--port", str(grpc_port)]


def open_recording(recording: Path, web: bool | None = None, bind: str = "127.0.0.1", web_port: int = 9090) -> int:
    web = not has_display() if web is None else web
    cmd = view_command(recording, web, bind, web_port)
    if web:
        log.info(f"serving the web viewer at http://{bind}:{web_port} (Ctrl-C stops it); from another machine: "
                 f"ssh -L {web_port}:localhost:{web_port} -L 9876:localhost:9876 THIS_HOST")
    return subprocess.call(cmd)
