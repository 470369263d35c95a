"""a2s-export: every format read back by its own reader (TUM by line format, COLMAP by pycolmap, g2o by
gtsam's reader, nerfstudio's transforms.json by its conventions), on a real 7-Scenes slice plus a tiny
generated capture, registered with known poses."""

from __future__ import annotations

import json
import re
from pathlib import Path

import gtsam
import numpy as np
import open3d as o3d
import pycolmap
import pytest
from PIL import Image
from support import SEVENSCENES, link_slice, need, ramp_rgb, write_png16, write_rgb

from a2s_slam.capture import open_capture
from a2s_slam.capture.ingest import IngestConfig, ingest
from a2s_slam.capture.workspace import Workspace
from a2s_slam.cli import workspace_status
from a2s_slam.export import (
    KeyframePoints,
    check_g2o,
    depth_as_image,
    export_colmap,
    export_g2o,
    export_main,
    export_nerfstudio,
    export_tum,
)
from a2s_slam.geometry import CV_FROM_GL, pose_from_quat_trans, rot_to_quat
from a2s_slam.graph import Edge, PoseGraph
from a2s_slam.pointcloud import points_from_depth, transform, voxel_keys
from a2s_slam.registration_store import VideoRegistration, save_registration

STRIDE, VOXEL = 8, 0.05
UNPLACED = 3  # a kitchen frame registration could not place
KEYFRAMES = {"kitchen": [0, 4, 8], "generic": [0, 2]}


def _generic_capture(folder):
    for i in range(12):
        write_rgb(folder / "rgb" / f"{i:04d}.png", ramp_rgb(i))
        write_png16(folder / "depth" / f"{i:04d}.png", np.full((24, 32), 1000 + 10 * i))
    (folder / "intrinsics.yaml").write_text("fx: 30\nfy: 31\ncx: 15.5\ncy: 11.5\nfps: 30\n")
    return folder


def _g2o(vertices: list[np.ndarray], edges: list[tuple[int, int]]) -> str:
    def se3(T):
        return " ".join(f"{x:.12g}" for x in (*T[:3, 3], *rot_to_quat(T[:3, :3])))
    info = "100 0 0 0 0 0 100 0 0 0 0 100 0 0 0 400 0 0 400 0 400"  # 21 upper-triangular entries
    lines = [f"VERTEX_SE3:QUAT {i} {se3(T)}" for i, T in enumerate(vertices)]
    lines += [f"EDGE_SE3:QUAT {i} {j} {se3(np.linalg.inv(vertices[i]) @ vertices[j])} {info}" for i, j in edges]
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    """kitchen (7-Scenes, reference poses, one frame unplaced) and generic registered; spare unregistered."""
    root = tmp_path_factory.mktemp("export")
    src = need(SEVENSCENES)
    link_slice([src / "camera-intrinsics.txt"] + [src / f"frame-{n:06d}.{k}" for n in range(0, 60, 2)
                                                   for k in ("color.jpg", "depth.png", "pose.txt")], root / "kitchen")
    generic = _generic_capture(root / "generic")
    ws = Workspace(root / "ws", create=True)
    ingest(ws, open_capture(root / "kitchen"), "kitchen", IngestConfig(fps=5))
    ingest(ws, open_capture(generic), "generic", IngestConfig(fps=10))
    ingest(ws, open_capture(generic), "spare", IngestConfig(fps=10))
    poses = {"kitchen": ws.video("kitchen").poses("reference")}
    poses["kitchen"][UNPLACED] = np.nan
    poses["generic"] = np.stack([pose_from_quat_trans([0, 0, np.sin(0.1 * k), np.cos(0.1 * k)], [3 + 0.1 * k, 1, 0])
                                 for k in range(len(ws.video("generic")))])
    regs = [VideoRegistration(v, "registered", "", poses[v], np.array(KEYFRAMES[v]), 0.9, ws.video(v).version)
            for v in KEYFRAMES]
    regs.append(VideoRegistration("spare", "unregistered", "no loop-closure candidates",
                                  np.full((len(ws.video("spare")), 4, 4), np.nan)))
    keys = {i: vk for i, vk in enumerate((v, k) for v in KEYFRAMES for k in KEYFRAMES[v])}
    graph = _g2o([poses[v][k] for v, k in keys.values()], [(0, 1), (1, 2), (3, 4), (2, 3)])
    with ws.writing():
        save_registration(ws, regs, graph, keys, {"edges": {}})
    ws.poses = poses  # what the exports must reproduce
    return ws


def _placed(ws):
    return [(v, k) for v in KEYFRAMES for k in range(len(ws.video(v))) if np.isfinite(ws.poses[v][k]).all()]


def test_tum_lines_parse_back_to_the_poses_and_source_timestamps(ws, tmp_path):
    export_tum(ws, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["generic.txt", "kitchen.txt"]  # not spare
    for v in KEYFRAMES:
        text = (tmp_path / f"{v}.txt").read_text().splitlines()
        assert text[0].startswith("# ") and "camera-to-world" in text[0]
        rows = [line for line in text if not line.startswith("#")]
        assert all(re.fullmatch(r"\d+\.\d{6}( -?\d+\.\d+){7}", r) for r in rows)
        data = np.array([[float(x) for x in r.split()] for r in rows])
        frames = [k for vv, k in _placed(ws) if vv == v]
        video = ws.video(v)
        np.testing.assert_allclose(data[:, 0], video.timestamps[frames], atol=1e-6)
        if v == "kitchen":  # 7-Scenes: frame number / 30
            np.testing.assert_allclose(data[:, 0], video.source_indices[frames] / 30, atol=1e-6)
        assert np.all(data[:, 7] >= 0)  # qw >= 0
        for row, k in zip(data, frames):
            np.testing.assert_allclose(pose_from_quat_trans(row[4:], row[1:4]), ws.poses[v][k], atol=1e-6)


def test_g2o_is_read_back_by_gtsam(ws, tmp_path):
    export_g2o(ws, tmp_path)
    graph, values = gtsam.readG2o(str(tmp_path / "graph.g2o"), True)
    assert values.size() == 5 and graph.size() == 4
    keys = json.loads((tmp_path / "graph_keys.json").read_text())
    assert [(keys[str(i)]["video"], keys[str(i)]["frame"]) for i in range(5)] == \
        [(v, k) for v in KEYFRAMES for k in KEYFRAMES[v]]
    v, k = keys["1"]["video"], keys["1"]["frame"]
    np.testing.assert_allclose(values.atPose3(1).matrix(), ws.poses[v][k], atol=1e-9)
    assert keys["1"]["timestamp"] == ws.video(v).timestamps[k]


def test_g2o_check_counts_the_priors_gtsam_skips(tmp_path):
    g = PoseGraph()
    for k in range(3):
        g.add_pose(k, pose_from_quat_trans([0, 0, 0, 1], [k, 0, 0]))
    for k in range(2):
        g.add_edge(Edge(k, k + 1, pose_from_quat_trans([0, 0, 0, 1], [1, 0, 0]), np.eye(6) * 100, "odometry", False))
    g.add_prior(2, g.initial[2], np.eye(6) * 10, kind="localizer")
    g.anchor(0)
    g.write_g2o(tmp_path / "g.g2o")
    assert check_g2o(tmp_path / "g.g2o") == (3, 2, {"localizer": 1, "anchor": 1})  # the gauge is no localizer prior
    assert len(PoseGraph.from_g2o(tmp_path / "g.g2o").priors) == 2  # what gtsam.readG2o leaves out


def test_colmap_model_is_read_back_by_pycolmap(ws, tmp_path):
    export_colmap(ws, tmp_path, text=True, stride=STRIDE, voxel=VOXEL)
    rec = pycolmap.Reconstruction(str(tmp_path / "sparse" / "0"))
    assert (tmp_path / "sparse" / "0" / "images.txt").is_file()
    placed = _placed(ws)
    assert rec.num_cameras() == 2 and rec.num_images() == len(placed) == rec.num_reg_images()
    expected_points = []  # every keyframe's depth at the stride, in the world, counted by voxel independently
    for v, keys in KEYFRAMES.items():
        for k in keys:
            frame = ws.video(v).read(k)
            expected_points.append(transform(ws.poses[v][k], points_from_depth(frame.depth, frame.K_depth, STRIDE)))
    assert rec.num_points3D() == len(voxel_keys(np.concatenate(expected_points), VOXEL))
    for v, k in placed:
        stored = ws.video(v).frames[k]
        image = rec.find_image_with_name(f"{v}/{k:06d}{Path(stored.rgb).suffix}")
        np.testing.assert_allclose(image.projection_center(), ws.poses[v][k][:3, 3], atol=1e-9)
        np.testing.assert_allclose(image.cam_from_world().rotation.matrix(), ws.poses[v][k][:3, :3].T, atol=1e-9)
        assert (tmp_path / "images" / image.name).read_bytes() == (ws.path / stored.rgb).read_bytes()
        assert image.camera.model == pycolmap.CameraModelId.PINHOLE
        K = stored.meta.K_rgb  # a2s pixel centres at integers, COLMAP's at +0.5
        np.testing.assert_allclose(image.camera.params, [K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5])
        assert image.num_points3D == (len(image.points2D) if k in KEYFRAMES[v] else 0)
    for point in list(rec.points3D.values())[::97]:
        (element,) = point.track.elements
        image = rec.images[element.image_id]
        observed = image.points2D[element.point2D_idx].xy
        np.testing.assert_allclose(image.camera.img_from_cam(image.cam_from_world() * point.xyz), observed, atol=1e-6)
        rgb = np.asarray(Image.open(tmp_path / "images" / image.name).convert("RGB"))
        col, row = np.floor(observed).astype(int)  # the pixel the observation falls in (corner origin)
        np.testing.assert_array_equal(point.color, rgb[row, col])


def test_nerfstudio_transforms_convert_back_to_the_poses(ws, tmp_path):
    export_nerfstudio(ws, tmp_path, symlink=True, stride=STRIDE, voxel=VOXEL)
    meta = json.loads((tmp_path / "transforms.json").read_text())
    assert meta["camera_model"] == "OPENCV" and "applied_transform" not in meta
    assert meta["depth_unit_scale_factor"] == 0.001
    placed = _placed(ws)
    assert len(meta["frames"]) == len(placed)
    for entry, (v, k) in zip(meta["frames"], placed):
        np.testing.assert_allclose(np.array(entry["transform_matrix"]) @ CV_FROM_GL, ws.poses[v][k], atol=1e-12)
        frame = ws.video(v).read(k)
        # flat, unique file names (nerfstudio's downscaled images_N/ folders keep only the name)
        assert entry["file_path"] == f"images/{v}_{k:06d}{Path(ws.video(v).frames[k].rgb).suffix}"
        assert (tmp_path / entry["file_path"]).is_symlink()
        assert np.array_equal(np.asarray(Image.open(tmp_path / entry["file_path"]).convert("RGB")), frame.rgb)
        depth = np.asarray(Image.open(tmp_path / entry["depth_file_path"]))
        assert depth.dtype == np.uint16 and depth.shape == frame.depth.shape
        np.testing.assert_array_equal(depth, np.round(frame.depth * 1000))
        K = frame.K_rgb  # two cameras, so the intrinsics stay per frame
        intrinsics = (entry["fl_x"], entry["fl_y"], entry["cx"], entry["cy"])
        assert intrinsics == (K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5)
        assert (entry["h"], entry["w"]) == frame.rgb.shape[:2]
    cloud = o3d.io.read_point_cloud(str(tmp_path / meta["ply_file_path"]))
    assert len(cloud.points) > 0 and cloud.has_colors()


def test_cli_skips_unregistered_videos_with_a_warning(ws, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        export_main(["--workspace", str(ws.path), "--format", "tum", "--out", str(tmp_path / "tum")])
    assert e.value.code == 0
    captured = capsys.readouterr()
    assert "unregistered" in captured.err and "spare" in captured.err and "no loop-closure candidates" in captured.err
    assert "wrote" in captured.out and not (tmp_path / "tum" / "spare.txt").exists()


def test_cli_help_and_a_clear_error_for_an_unregistered_workspace(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        export_main(["--help"])
    assert e.value.code == 0 and "nerfstudio" in capsys.readouterr().out
    bare = Workspace(tmp_path / "ws", create=True)
    ingest(bare, open_capture(_generic_capture(tmp_path / "generic")), "generic", IngestConfig(fps=10))
    with pytest.raises(SystemExit) as e:
        export_main(["--workspace", str(bare.path), "--format", "colmap", "--out", str(tmp_path / "out")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "not registered yet" in err and "a2s-register" in err
    with bare.writing():  # registered, but no video placed
        save_registration(bare, [VideoRegistration("generic", "unregistered", "too few frames",
                                                   np.full((4, 4, 4), np.nan))], "", {}, {})
    with pytest.raises(SystemExit) as e:
        export_main(["--workspace", str(bare.path), "--format", "tum", "--out", str(tmp_path / "out")])
    assert e.value.code == 2 and "no registered video to export" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_video_re_ingested_since_its_registration_is_not_exported_with_its_old_poses(tmp_path, capsys):
    """A re-ingest at another rate (or from a changed source) is another version: its old poses would be
    applied to other frames. Export refuses, naming the file and the fix; status says stale."""
    ws = Workspace(tmp_path / "ws", create=True)
    generic = _generic_capture(tmp_path / "generic")
    ingest(ws, open_capture(generic), "generic", IngestConfig(fps=10))
    n = len(ws.video("generic"))
    with ws.writing():
        save_registration(ws, [VideoRegistration("generic", "registered", "", np.tile(np.eye(4), (n, 1, 1)),
                                                 np.array([0]), 0.9, ws.video("generic").version)], "", {}, {})
    with pytest.raises(SystemExit) as e:
        export_main(["--workspace", str(ws.path), "--format", "tum", "--out", str(tmp_path / "before")])
    assert e.value.code == 0 and (tmp_path / "before" / "generic.txt").is_file()
    assert workspace_status(ws)["videos"][0]["registration"] == "registered"
    ingest(ws, open_capture(generic), "generic", IngestConfig(fps=5))
    with pytest.raises(SystemExit) as e:
        export_main(["--workspace", str(ws.path), "--format", "tum", "--out", str(tmp_path / "after")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "poses/generic.npy" in err and "re-ingested" in err and "a2s-register" in err
    assert workspace_status(ws)["videos"][0]["registration"].startswith("stale")


def test_keyframe_points_keep_the_first_point_per_voxel_however_often_they_are_compacted(monkeypatch):
    rng = np.random.default_rng(0)
    batches = [(i, rng.uniform(0, 1, (50, 3)), rng.uniform(0, 9, (50, 2)), rng.integers(0, 255, (50, 3), np.uint8))
               for i in range(1, 9)]
    results = []
    for compact_at in (10**9, 30):
        monkeypatch.setattr(KeyframePoints, "COMPACT_AT", compact_at)
        gathered = KeyframePoints(0.2)
        for batch in batches:
            gathered.add(*batch)
        results.append(gathered.arrays())
    for a, b in zip(*results):
        np.testing.assert_array_equal(a, b)
    owner, points = results[0][:2]
    assert len(points) == len(voxel_keys(np.concatenate([b[1] for b in batches]), 0.2))
    assert np.all(np.diff(owner) >= 0) and set(owner) <= set(range(1, 9))


def test_graph_files_of_an_unregistered_workspace_say_what_to_do(tmp_path):
    from a2s_slam.capture.workspace import Workspace
    from a2s_slam.errors import A2SError
    from a2s_slam.registration_store import graph_files

    ws = Workspace(tmp_path / "ws", create=True)
    with pytest.raises(A2SError, match="run a2s-register"):
        graph_files(ws)


def test_nerfstudio_depth_covers_the_colour_image_where_the_depth_camera_has_its_own_intrinsics():
    """nerfstudio stretches a depth map over the image with the colour intrinsics only: a depth map with
    its own (here narrower, off-centre) intrinsics is resampled so that a depth edge lands where it is."""
    K_rgb = np.array([[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]])  # 32 x 24 colour
    K_depth = np.array([[20.0, 0, 7.0], [0, 20.0, 5.5], [0, 0, 1]])  # 16 x 12 depth, narrower and off-centre
    v, u = np.mgrid[:12, :16]
    x = (u - K_depth[0, 2]) / K_depth[0, 0]  # each depth pixel's ray, x / z
    depth = np.where(x < -0.2, 1.0, 2.0).astype(np.float32)  # a step where the rays pass x / z = -0.2
    out = depth_as_image(depth, K_depth, K_rgb, (32, 24))
    s = 0.5  # the colour intrinsics at the depth map's resolution: each column's ray, x / z
    ray = (np.arange(16) - ((K_rgb[0, 2] + 0.5) * s - 0.5)) / (K_rgb[0, 0] * s)
    seen = np.abs(ray * K_depth[0, 0] + K_depth[0, 2] - 7.5) < 8  # within the depth camera's field
    clear = np.abs(ray + 0.2) > 1.0 / K_depth[0, 0]  # a depth pixel away from the step
    assert np.array_equal(out[6][seen & clear], np.where(ray < -0.2, 1.0, 2.0)[seen & clear])
    assert (out[6][~seen] == 0).all() and (~seen).any() and (seen & clear & (ray < -0.2)).any()
    assert not np.array_equal(depth[6][seen & clear], out[6][seen & clear])  # as stored it would be off
    scaled = np.diag([s, s, 1]) @ K_rgb
    scaled[:2, 2] += 0.5 * s - 0.5
    assert depth_as_image(depth, scaled, K_rgb, (32, 24)) is depth  # proportional intrinsics: as stored
