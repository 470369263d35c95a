"""`a2s-export`: a registered workspace in the formats other tools read (docs/export.md).

    tum         DIR/<video>.txt: `timestamp tx ty tz qx qy qz qw`, T_world_cam, OpenCV camera axes
    g2o         DIR/graph.g2o (the pose graph as registered) + DIR/graph_keys.json (vertex -> frame)
    colmap      DIR/sparse/0 (binary; text too with --colmap-text) + DIR/images/<video>/<frame>.<ext>
    nerfstudio  DIR/transforms.json + DIR/images/<video>_<frame>.<ext> + DIR/depth/<video>_<frame>.png
                (uint16 millimetres) + DIR/points.ply (the keyframe points, for splatfacto)

Only videos registered into the scene are exported, and of them only frames with a finite pose; the
unregistered ones are named in a warning. Conversions happen here and nowhere else:

- a2s intrinsics put pixel centres at integer coordinates (OpenCV, as ``points_from_depth`` uses them);
  COLMAP and nerfstudio put them at +0.5 (origin at the image corner), so cx and cy gain half a pixel;
- COLMAP stores world-to-camera poses (``cam_from_world``): the inverse of T_world_cam;
- nerfstudio wants camera-to-world with OpenGL camera axes: ``T_world_cam @ CV_FROM_GL``.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from a2s_slam.capture.frame import Frame
from a2s_slam.capture.workspace import StoredFrame, StoredVideo, Workspace, atomic_write
from a2s_slam.cli import run_command
from a2s_slam.errors import A2SError
from a2s_slam.geometry import CV_FROM_GL, project_to_so3, rot_to_quat, scale_intrinsics
from a2s_slam.log import log, out, progress, setup_logging
from a2s_slam.pointcloud import points_from_depth, transform
from a2s_slam.registration_store import graph_files, load_registration

FORMATS = ("tum", "g2o", "colmap", "nerfstudio")
HALF_PIXEL = 0.5  # a2s pixel centres are at integers; COLMAP's and nerfstudio's at +0.5
MAX_DEPTH_MM = 65535  # largest depth a uint16 PNG in millimetres holds
TUM_HEADER = ("# a2s {video}: T_world_cam (camera-to-world, OpenCV camera axes: x right, y down, z forward), "
              "world = the registered scene frame, metres; source timestamps in seconds\n"
              "# timestamp tx ty tz qx qy qz qw\n")


@dataclass
class Placed:
    """A stored frame that registration placed in the scene."""

    video: StoredVideo
    k: int  # index into the video's stored frames
    T_world_cam: np.ndarray
    keyframe: bool

    @property
    def stored(self) -> StoredFrame:
        return self.video.frames[self.k]


def registered_videos(ws: Workspace) -> list[tuple[StoredVideo, np.ndarray, set[int]]]:
    """(video, T_world_cam per stored frame, keyframe indices) of every registered video; warns about the rest."""
    regs = load_registration(ws)
    skipped = [r for r in regs.values() if r.state != "registered"]
    if skipped:
        log.warning("not exported (unregistered): " + ", ".join(f"{r.name} ({r.reason or 'no reason recorded'})"
                                                                for r in skipped))
    chosen = []
    for reg in regs.values():
        if reg.state != "registered":
            continue
        video = ws.video(reg.name)
        if reg.version != video.version or len(reg.T_world_cam) != len(video):
            raise A2SError(f"{ws.path}/registration/poses/{reg.name}.npy: '{reg.name}' was re-ingested since it was "
                           f"registered (its poses are for {len(reg.T_world_cam)} frames of the earlier version; "
                           f"{len(video)} are stored now); run a2s-register --workspace {ws.path} again")
        chosen.append((video, reg.T_world_cam, set(np.asarray(reg.keyframes).tolist())))
    if not chosen:
        raise A2SError(f"{ws.path}: no registered video to export (registration placed none of "
                       f"{', '.join(regs) or 'the videos'}); see {ws.path}/registration/report.json")
    return chosen


def placed_frames(ws: Workspace) -> list[Placed]:
    """Every frame with a finite pose, of every registered video, in video then time order."""
    chosen = registered_videos(ws)
    frames = [Placed(video, k, T, k in keys) for video, poses, keys in chosen
              for k, T in enumerate(poses) if np.all(np.isfinite(T))]
    empty = [video.name for video, poses, _ in chosen if not np.isfinite(poses).all(axis=(1, 2)).any()]
    if empty and frames:
        log.warning("not exported (registered, but no frame placed): " + ", ".join(empty))
    if not frames:
        raise A2SError(f"{ws.path}: the registered videos have no placed frame (every pose is NaN); "
                       f"run a2s-register --workspace {ws.path} again")
    return frames


# --- TUM ------------------------------------------------------------------------------------

def export_tum(ws: Workspace, out_dir: Path) -> str:
    """One TUM trajectory file per registered video; returns what was written."""
    frames = placed_frames(ws)
    for name in dict.fromkeys(f.video.name for f in frames):
        lines = [tum_line(f.stored.meta.timestamp, f.T_world_cam) for f in frames if f.video.name == name]
        atomic_write(out_dir / f"{name}.txt", (TUM_HEADER.format(video=name) + "".join(lines)).encode())
    return f"{len({f.video.name for f in frames})} TUM trajectories ({len(frames)} poses) as {out_dir}/<video>.txt"


def tum_line(timestamp: float, T: np.ndarray) -> str:
    t, q = T[:3, 3], rot_to_quat(T[:3, :3])  # qw >= 0
    return f"{timestamp:.6f} " + " ".join(f"{x:.9f}" for x in (*t, *q)) + "\n"


# --- g2o ------------------------------------------------------------------------------------

def export_g2o(ws: Workspace, out_dir: Path) -> str:
    """The pose graph file as registered, checked with GTSAM's reader, and its vertex -> frame map."""
    registered = {video.name for video, _, _ in registered_videos(ws)}
    graph, keys = graph_files(ws)
    if not graph.is_file():
        raise A2SError(f"{graph}: missing; run a2s-register --workspace {ws.path} again")
    videos = {name: ws.video(name) for name in {v for v, _ in keys.values()}}
    regs = load_registration(ws)
    for name, video in videos.items():  # the registered ones were checked above; the graph holds all
        if name in regs and regs[name].version != video.version:
            raise A2SError(f"{ws.path}/registration/graph_keys.json: '{name}' was re-ingested since it was "
                           f"registered, so the graph's vertices name frames it no longer has; "
                           f"run a2s-register --workspace {ws.path} again")
    dst = out_dir / "graph.g2o"
    atomic_write(dst, graph.read_bytes())
    n_vertices, n_edges, priors = check_g2o(dst)
    key_map = {str(i): {"video": v, "frame": k, "timestamp": videos[v].frames[k].meta.timestamp,
                        "registered": v in registered} for i, (v, k) in sorted(keys.items())}
    atomic_write(out_dir / "graph_keys.json", json.dumps(key_map, indent=2).encode())
    kinds = ", ".join(f"{n} {kind}" for kind, n in sorted(priors.items()))
    about = (f", {sum(priors.values())} priors as EDGE_SE3_PRIOR ({kinds}), which gtsam.readG2o skips "
             "(a2s_slam.graph.PoseGraph.from_g2o reads them)") if priors else ""
    return (f"pose graph ({n_vertices} vertices, {n_edges} edges{about}) to {dst} and its vertex map to "
            "graph_keys.json")


def check_g2o(path: Path) -> tuple[int, int, dict[str, int]]:
    """Read ``path`` with gtsam.readG2o (3-D); it must hold every VERTEX_SE3:QUAT and EDGE_SE3:QUAT line.
    Its reader skips EDGE_SE3_PRIOR lines, so they are counted apart, by kind (the ``# a2s kind=`` line
    before each: the gauge ``anchor``, ``localizer`` priors; ``?`` where a file has no such line).
    Returns (vertices, edges, {kind: priors})."""
    import gtsam

    lines = path.read_text().splitlines()
    n_vertices = sum(line.startswith("VERTEX_SE3:QUAT ") for line in lines)
    n_edges = sum(line.startswith("EDGE_SE3:QUAT ") for line in lines)
    priors = Counter(prev.split("kind=", 1)[1].split()[0] if prev.startswith("# a2s kind=") else "?"
                     for prev, line in zip([""] + lines, lines) if line.startswith("EDGE_SE3_PRIOR "))
    try:
        graph, values = gtsam.readG2o(str(path), True)
    except (ValueError, RuntimeError) as e:
        raise A2SError(f"{path}: GTSAM cannot read this pose graph ({e}); run a2s-register again") from None
    if values.size() != n_vertices or graph.size() != n_edges:
        raise A2SError(f"{path}: GTSAM read {values.size()} of {n_vertices} vertices and {graph.size()} of "
                       f"{n_edges} edges, so the graph file is damaged; run a2s-register again")
    return n_vertices, n_edges, dict(priors)


# --- shared by COLMAP and nerfstudio ----------------------------------------------------------

def copy_image(ws: Workspace, f: Placed, dst: Path, symlink: bool) -> None:
    """Copy (or symlink) a frame's RGB file, in its source encoding (never re-encoded), to ``dst``."""
    src = ws.path / f.stored.rgb
    if symlink:
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = dst.with_name(f".{dst.name}.tmp{os.getpid()}")
        tmp.unlink(missing_ok=True)
        os.symlink(src.resolve(), tmp)
        os.replace(tmp, dst)
    else:
        atomic_write(dst, src.read_bytes())


def pixel_camera(ws: Workspace, f: Placed) -> tuple[int, int, float, float, float, float]:
    """(width, height, fx, fy, cx, cy) of a frame's RGB image, principal point in the +0.5 pixel convention."""
    with Image.open(ws.path / f.stored.rgb) as im:  # reads the header only
        w, h = im.size
    K = f.stored.meta.K_rgb
    return w, h, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]) + HALF_PIXEL, float(K[1, 2]) + HALF_PIXEL


def keyframe_points(frame: Frame, T_world_cam: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth back-projected every ``stride`` depth pixels: (points_world (n, 3), their pixel in the RGB image
    (n, 2), a2s/OpenCV convention, and its colour (n, 3) uint8), for points that fall inside the RGB image."""
    points_cam = points_from_depth(frame.depth, frame.K_depth, stride)
    uvw = points_cam @ frame.K_rgb.T
    uv = uvw[:, :2] / uvw[:, 2:]
    h, w = frame.rgb.shape[:2]
    inside = (uv[:, 0] >= -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < h - 0.5)
    uv = uv[inside]
    col, row = np.floor(uv + 0.5).astype(np.int64).T  # the pixel each point falls in
    return transform(T_world_cam, points_cam[inside]), uv, frame.rgb[row, col]


def first_per_voxel(points: np.ndarray, voxel: float) -> np.ndarray:
    """Sorted indices of the first point in each occupied voxel (earlier keyframes win)."""
    if not len(points):
        return np.zeros(0, dtype=np.int64)
    _, first = np.unique(np.floor(points / voxel).astype(np.int64), axis=0, return_index=True)
    return np.sort(first)


class KeyframePoints:
    """Keyframe depth points gathered one per voxel: the first keyframe to reach a voxel keeps it."""

    COMPACT_AT = 2_000_000  # raw points held before what was gathered is downsampled (bounds memory only)

    def __init__(self, voxel: float):
        self.voxel, self.parts, self.compacted = voxel, [], 0

    def add(self, owner: int, points: np.ndarray, uv: np.ndarray, rgb: np.ndarray) -> None:
        self.parts.append((np.full(len(points), owner), points, uv, rgb))
        if sum(len(p[0]) for p in self.parts) > max(self.COMPACT_AT, 2 * self.compacted):
            self.parts = [self.arrays()]
            self.compacted = len(self.parts[0][0])

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(owner (n,), points_world (n, 3), uv (n, 2), rgb (n, 3)), owners in the order they were added."""
        if not self.parts:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 3), np.uint8)
        owner, points, uv, rgb = (np.concatenate([p[i] for p in self.parts]) for i in range(4))
        keep = first_per_voxel(points, self.voxel)
        return owner[keep], points[keep], uv[keep], rgb[keep]


def write_ply(path: Path, points: np.ndarray, rgb: np.ndarray) -> None:
    """Coloured points as a binary little-endian PLY (what nerfstudio's ply_file_path and viewers read)."""
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(points)}\nproperty double x\n"
              "property double y\nproperty double z\nproperty uchar red\nproperty uchar green\n"
              "property uchar blue\nend_header\n")
    rows = np.zeros(len(points), dtype=[("xyz", "<f8", 3), ("rgb", "u1", 3)])
    rows["xyz"], rows["rgb"] = points, rgb
    atomic_write(path, header.encode() + rows.tobytes())


# --- COLMAP ---------------------------------------------------------------------------------

def export_colmap(ws: Workspace, out_dir: Path, text: bool = False, symlink: bool = False, stride: int = 8,
                  voxel: float = 0.05) -> str:
    """A pycolmap.Reconstruction of every placed frame (PINHOLE cameras) and the keyframes' depth points."""
    import pycolmap

    frames = placed_frames(ws)
    names, gathered = [], KeyframePoints(voxel)
    with progress() as bar:
        task = bar.add_task("colmap: images and keyframe points", total=len(frames))
        for image_id, f in enumerate(frames, start=1):
            names.append(f"{f.video.name}/{f.k:06d}{Path(f.stored.rgb).suffix}")
            copy_image(ws, f, out_dir / "images" / names[-1], symlink)
            if f.keyframe:
                gathered.add(image_id, *keyframe_points(f.video.read(f.k), f.T_world_cam, stride))
            bar.advance(task)
    owner, points, uv, rgb = gathered.arrays()  # owners ascending: each image's points are one run
    uv = uv + HALF_PIXEL  # COLMAP's pixel convention
    point2D_idx = np.arange(len(owner)) - np.searchsorted(owner, owner)  # position within its image's run
    rec, cameras = pycolmap.Reconstruction(), {}
    for image_id, (f, name) in enumerate(zip(frames, names), start=1):
        params = pixel_camera(ws, f)
        if params not in cameras:
            cameras[params] = len(cameras) + 1
            w, h, *pinhole = params
            rec.add_camera_with_trivial_rig(pycolmap.Camera(model="PINHOLE", width=w, height=h, params=pinhole,
                                                            camera_id=cameras[params]))
        run = slice(*np.searchsorted(owner, [image_id, image_id + 1]))
        image = pycolmap.Image(name=name, keypoints=uv[run], camera_id=cameras[params], image_id=image_id)
        rec.add_image_with_trivial_frame(image, cam_from_world(f.T_world_cam))
    for image_id, idx, xyz, colour in zip(owner.tolist(), point2D_idx.tolist(), points, rgb):
        rec.add_point3D(xyz, pycolmap.Track([pycolmap.TrackElement(image_id, idx)]), colour)
    rec.update_point_3d_errors()
    model = write_model(rec, out_dir / "sparse" / "0", text)
    return (f"COLMAP model ({len(cameras)} cameras, {len(frames)} images, {len(points)} points) to {model}, "
            f"images {'linked' if symlink else 'copied'} to {out_dir / 'images'}")


def cam_from_world(T_world_cam: np.ndarray):
    """pycolmap.Rigid3d world -> camera of a camera-to-world pose."""
    import pycolmap

    R = project_to_so3(T_world_cam[:3, :3]).T
    return pycolmap.Rigid3d(pycolmap.Rotation3d(rot_to_quat(R)), -R @ T_world_cam[:3, 3])


def write_model(rec, model_dir: Path, text: bool) -> Path:
    """Write ``rec`` to a new folder, check pycolmap reads it back whole, then put it at ``model_dir``."""
    import pycolmap

    tmp, old = model_dir.with_name(f".{model_dir.name}.tmp"), model_dir.with_name(f".{model_dir.name}.old")
    for d in (tmp, old):
        shutil.rmtree(d, ignore_errors=True)
    tmp.mkdir(parents=True)
    rec.write_binary(str(tmp))
    if text:
        rec.write_text(str(tmp))
    back = pycolmap.Reconstruction(str(tmp))
    if (back.num_cameras(), back.num_images(), back.num_points3D()) != \
            (rec.num_cameras(), rec.num_images(), rec.num_points3D()):
        raise A2SError(f"{tmp}: pycolmap read back {back.summary()} instead of what was written; "
                       "is the disk full? Run the export again")
    if model_dir.exists():
        os.replace(model_dir, old)
    os.replace(tmp, model_dir)
    shutil.rmtree(old, ignore_errors=True)
    return model_dir


# --- nerfstudio -----------------------------------------------------------------------------

def export_nerfstudio(ws: Workspace, out_dir: Path, symlink: bool = False, stride: int = 8,
                      voxel: float = 0.05) -> str:
    """transforms.json (OpenGL camera axes), images, uint16 millimetre depth and the keyframe points."""
    frames = placed_frames(ws)
    entries, gathered = [], KeyframePoints(voxel)
    with progress() as bar:
        task = bar.add_task("nerfstudio: images and depth", total=len(frames))
        for f in frames:
            frame, stem = f.video.read(f.k), f"{f.video.name}_{f.k:06d}"  # flat: see docs/export.md
            image_path, depth_path = f"images/{stem}{Path(f.stored.rgb).suffix}", f"depth/{stem}.png"
            copy_image(ws, f, out_dir / image_path, symlink)
            w, h, fx, fy, cx, cy = pixel_camera(ws, f)
            atomic_write(out_dir / depth_path, depth_png_mm(depth_as_image(frame.depth, frame.K_depth,
                                                                           frame.K_rgb, (w, h))))
            entries.append({"file_path": image_path, "depth_file_path": depth_path,
                            "transform_matrix": (f.T_world_cam @ CV_FROM_GL).tolist(),  # OpenGL camera axes
                            "fl_x": fx, "fl_y": fy, "cx": cx, "cy": cy, "w": w, "h": h})
            if f.keyframe:
                gathered.add(0, *keyframe_points(frame, f.T_world_cam, stride))
            bar.advance(task)
    _, points, _, rgb = gathered.arrays()
    write_ply(out_dir / "points.ply", points, rgb)
    meta = {"camera_model": "OPENCV", "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0,
            **shared_intrinsics(entries), "depth_unit_scale_factor": 0.001, "ply_file_path": "points.ply",
            "frames": entries}
    atomic_write(out_dir / "transforms.json", json.dumps(meta, indent=2).encode())
    return (f"nerfstudio dataset ({len(entries)} frames, {len(points)} points) to {out_dir / 'transforms.json'}, "
            f"images {'linked' if symlink else 'copied'}, depth in {out_dir / 'depth'}")


def shared_intrinsics(entries: list[dict]) -> dict:
    """Intrinsics every frame shares, moved from the frames to the top of transforms.json."""
    shared = {}
    for key in ("fl_x", "fl_y", "cx", "cy", "w", "h"):
        if len({e[key] for e in entries}) == 1:
            shared[key] = entries[0][key]
            for e in entries:
                del e[key]
    return shared


def depth_as_image(depth: np.ndarray, K_depth: np.ndarray, K_rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The depth map as nerfstudio reads it, the colour image's field at the depth map's resolution
    (nerfstudio resizes it to the image and knows only the colour intrinsics): as stored where K_depth
    is K_rgb scaled to it, else resampled there (nearest depth pixel along each ray; the two cameras
    share their centre, so a pixel's ray maps by K_depth K⁻¹ whatever its depth)."""
    dh, dw = depth.shape
    K = scale_intrinsics(K_rgb, size, (dw, dh))
    if np.allclose(K, K_depth, atol=1e-6, rtol=1e-6):
        return depth
    v, u = np.mgrid[:dh, :dw]
    src = np.stack([u, v, np.ones_like(u)], -1) @ (K_depth @ np.linalg.inv(K)).T
    su, sv = np.round(src[..., 0] / src[..., 2]).astype(int), np.round(src[..., 1] / src[..., 2]).astype(int)
    inside = (su >= 0) & (su < dw) & (sv >= 0) & (sv < dh)
    out = np.zeros_like(depth)
    out[inside] = depth[sv[inside], su[inside]]
    return out


def depth_png_mm(depth: np.ndarray) -> bytes:
    """Depth in metres as a 16-bit PNG in millimetres, 0 = invalid (also for depth beyond 65.535 m)."""
    mm = np.round(np.asarray(depth, dtype=np.float64) * 1000.0)
    mm[~np.isfinite(mm) | (mm < 0) | (mm > MAX_DEPTH_MM)] = 0
    buf = io.BytesIO()
    Image.fromarray(mm.astype(np.uint16)).save(buf, format="PNG")
    return buf.getvalue()


# --- console script -------------------------------------------------------------------------

@run_command
def export_main(argv=None):
    p = argparse.ArgumentParser(
        prog="a2s-export",
        description="Write a registered workspace in a format other tools open: TUM trajectories (evo), the "
                    "g2o pose graph, a COLMAP model, or a nerfstudio dataset. Only registered videos are "
                    "exported (the others are named in a warning); conventions are converted as in "
                    "docs/export.md.",
        epilog="examples:\n  a2s-export --workspace ws --format tum --out export/tum && evo_traj tum export/tum/*.txt\n"
               "  a2s-export --workspace ws --format colmap --out export/colmap --colmap-text\n"
               "  a2s-export --workspace ws --format nerfstudio --out export/ns && ns-train depth-nerfacto "
               "--data export/ns",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workspace", "-w", type=Path, required=True, metavar="WS", help="a registered workspace")
    p.add_argument("--format", "-f", required=True, choices=FORMATS)
    p.add_argument("--out", "-o", type=Path, required=True, metavar="DIR",
                   help="output folder (created if new; files of the same name are replaced)")
    p.add_argument("--colmap-text", action="store_true", help="colmap: also write the model as text files")
    p.add_argument("--symlink-images", action="store_true",
                   help="colmap, nerfstudio: link images to the workspace's files instead of copying them")
    p.add_argument("--point-stride", type=int, default=8, metavar="PX",
                   help="colmap, nerfstudio: back-project every PX-th depth pixel of each keyframe (default 8)")
    p.add_argument("--voxel", type=float, default=0.05, metavar="M",
                   help="colmap, nerfstudio: keep one keyframe point per voxel of M metres (default 0.05)")
    p.add_argument("-v", "--verbose", action="store_true", help="log debugging detail too")
    args = p.parse_args(argv)
    setup_logging(args.verbose)
    if args.point_stride < 1 or not args.voxel > 0:
        raise A2SError(f"--point-stride must be >= 1 and --voxel > 0 (got {args.point_stride} and {args.voxel})")
    if args.out.exists() and not args.out.is_dir():
        raise A2SError(f"--out {args.out}: is a file; give a folder (created if new)")
    ws = Workspace(args.workspace)
    if args.format == "tum":
        summary = export_tum(ws, args.out)
    elif args.format == "g2o":
        summary = export_g2o(ws, args.out)
    elif args.format == "colmap":
        summary = export_colmap(ws, args.out, args.colmap_text, args.symlink_images, args.point_stride, args.voxel)
    else:
        summary = export_nerfstudio(ws, args.out, args.symlink_images, args.point_stride, args.voxel)
    out.print(f"wrote {summary}", highlight=False, soft_wrap=True)
