"""Every format adapter: real slices of Record3D and 7-Scenes, generated TUM and generic folders."""

from __future__ import annotations

import json
import zipfile

import gtsam
import liblzfse
import numpy as np
import pytest
from support import RECORD3D, need, ramp_rgb, write_png16, write_rgb

from a2s_slam.capture import open_capture
from a2s_slam.capture.formats.tum import nearest
from a2s_slam.errors import CaptureError


def test_record3d_full_capture_metadata():
    src = open_capture(need(RECORD3D))
    meta = json.loads((RECORD3D / "metadata").read_text())
    assert src.format == "record3d" and len(src) == 626
    assert src.fps == pytest.approx(30.0)
    f = src.meta(0)
    K = np.asarray(meta["K"]).reshape(3, 3).T
    assert f.K_rgb[0, 0] == pytest.approx(717.0637, abs=1e-3) and f.K_rgb[1, 2] == pytest.approx(485.183, abs=1e-3)
    np.testing.assert_allclose(f.K_rgb, K)
    # depth is 256 rows x 192 cols under a 960 x 720 RGB, spanning the same field: focal lengths scaled
    # by 192/720, and so is each pixel centre, so the principal point is (c + 0.5) s - 0.5
    s = 192 / 720
    np.testing.assert_allclose(f.K_depth[[0, 1], [0, 1]], K[[0, 1], [0, 1]] * s)
    np.testing.assert_allclose(f.K_depth[:2, 2], (K[:2, 2] + 0.5) * s - 0.5)
    # so the two images' edges coincide: the colour image's corners (-0.5 and w - 0.5) are the depth map's
    edges = np.array([[-0.5, -0.5, 1], [719.5, 959.5, 1]])
    np.testing.assert_allclose((edges @ np.linalg.inv(K).T @ f.K_depth.T)[:, :2], [[-0.5, -0.5], [191.5, 255.5]],
                               atol=1e-9)


def test_record3d_frames_and_pose_conversion(record3d_slice):
    src = open_capture(record3d_slice)
    meta = json.loads((RECORD3D / "metadata").read_text())
    assert len(src) == 30
    for i in (0, 17, 29):
        frame = src.read(i)
        assert frame.rgb.shape == (960, 720, 3) and frame.rgb.dtype == np.uint8
        assert frame.depth.shape == (256, 192) and frame.depth.dtype == np.float32
        raw = np.frombuffer(liblzfse.decompress((RECORD3D / "rgbd" / f"{i}.depth").read_bytes()), np.float32)
        np.testing.assert_array_equal(frame.depth.ravel(), raw)  # metres as stored: no scaling
        valid = frame.depth[frame.depth > 0]
        assert 0.2 < valid.min() and valid.max() < 6.0  # an office seen from a hand-held phone
        assert set(np.unique(frame.confidence)) <= {0, 1, 2}
        assert frame.timestamp == pytest.approx(i / 30)
        # ARKit camera (x right, y up, z back) -> OpenCV (x right, y down, z forward), checked with gtsam's
        # own quaternion: camera x axes agree, y and z are flipped, positions are the same.
        qx, qy, qz, qw, tx, ty, tz = meta["poses"][i]
        R_arkit = gtsam.Rot3.Quaternion(qw, qx, qy, qz).matrix()
        T = frame.device_pose
        np.testing.assert_allclose(T[:3, 0], R_arkit[:, 0], atol=1e-9)
        np.testing.assert_allclose(T[:3, 1], -R_arkit[:, 1], atol=1e-9)
        np.testing.assert_allclose(T[:3, 2], -R_arkit[:, 2], atol=1e-9)
        np.testing.assert_allclose(T[:3, 3], [tx, ty, tz])
        assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
        assert frame.reference_pose is None  # ARKit poses are odometry, not ground truth


def test_r3d_zip_reads_like_the_folder(record3d_slice, tmp_path):
    r3d = tmp_path / "dance.r3d"
    with zipfile.ZipFile(r3d, "w") as z:
        z.write(record3d_slice / "metadata", "metadata")
        for i in range(30):
            for k in (".jpg", ".depth", ".conf"):
                z.write(record3d_slice / "rgbd" / f"{i}{k}", f"rgbd/{i}{k}")
    folder, zipped = open_capture(record3d_slice), open_capture(r3d)
    assert zipped.format == "record3d" and len(zipped) == 30
    a, b = folder.read(7), zipped.read(7)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.device_pose, b.device_pose)


def test_sevenscenes_slice(sevenscenes_slice):
    src = open_capture(sevenscenes_slice)
    assert src.format == "7scenes" and len(src) == 30
    np.testing.assert_allclose(src.meta(0).K_depth, [[585, 0, 320], [0, 585, 240], [0, 0, 1]])
    frame = src.read(5)  # frame-000010
    assert frame.source_index == 10 and frame.timestamp == pytest.approx(10 / 30)
    assert frame.rgb.shape == (480, 640, 3) and frame.depth.shape == (480, 640)
    raw = np.asarray(__import__("PIL.Image").Image.open(sevenscenes_slice / "frame-000010.depth.png"))
    ok = (raw > 0) & (raw < 65535)
    np.testing.assert_allclose(frame.depth[ok], raw[ok] / 1000.0, rtol=1e-6)
    assert np.all(frame.depth[~ok] == 0)
    assert 0.4 < frame.depth[ok].min() and frame.depth.max() < 5.0
    T, stored = frame.reference_pose, np.loadtxt(sevenscenes_slice / "frame-000010.pose.txt")
    R = T[:3, :3]  # the file's rotation is orthonormal only to about 4e-4; the adapter gives the nearest rotation
    assert np.abs(R.T @ R - np.eye(3)).max() < 1e-12 and np.linalg.det(R) == pytest.approx(1, abs=1e-12)
    assert np.abs(stored[:3, :3].T @ stored[:3, :3] - np.eye(3)).max() > 1e-5
    np.testing.assert_allclose(T, stored, atol=1e-3)
    assert frame.device_pose is None
    np.testing.assert_allclose(frame.K_rgb, frame.K_depth)  # no color-intrinsics.txt: the depth camera's K


def test_sevenscenes_colour_intrinsics_in_the_parent_folder(sevenscenes_slice):
    (sevenscenes_slice.parent / "color-intrinsics.txt").write_text("525 0 320\n0 525 240\n0 0 1\n")
    src = open_capture(sevenscenes_slice)
    np.testing.assert_allclose(src.meta(3).K_rgb, [[525, 0, 320], [0, 525, 240], [0, 0, 1]])
    np.testing.assert_allclose(src.meta(3).K_depth, [[585, 0, 320], [0, 585, 240], [0, 0, 1]])
    assert sevenscenes_slice.parent / "color-intrinsics.txt" in src.files()  # part of the source checksum
    (sevenscenes_slice / "color-intrinsics.txt").write_text("525 0 320\n0 525 240\n1 0 1\n")
    with pytest.raises(CaptureError, match=r"kitchen/color-intrinsics.txt: not a camera matrix"):
        open_capture(sevenscenes_slice)


def _tum_folder(root, rgb_times, depth_times, gt_times):
    root.mkdir(parents=True)
    lines = {"rgb.txt": [], "depth.txt": []}
    for k, t in enumerate(rgb_times):
        write_rgb(root / "rgb" / f"{t:.6f}.png", ramp_rgb(k))
        lines["rgb.txt"].append(f"{t:.6f} rgb/{t:.6f}.png")
    for k, t in enumerate(depth_times):
        write_png16(root / "depth" / f"{t:.6f}.png", np.full((24, 32), 5000 + 500 * k))  # 1 m + 0.1 m * k
        lines["depth.txt"].append(f"{t:.6f} depth/{t:.6f}.png")
    for name, rows in lines.items():
        (root / name).write_text("# timestamp filename\n" + "\n".join(rows) + "\n")
    gt = ["# timestamp tx ty tz qx qy qz qw"]
    for t in gt_times:  # camera moves along x at 1 m/s, rotated 90 degrees about z
        gt.append(f"{t:.4f} {t - 100:.4f} 0 0 0 0 0.7071067811865476 0.7071067811865476")
    (root / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    return root


def test_tum_association_depth_scale_and_groundtruth(tmp_path):
    rgb_t = 100 + np.arange(6) / 30
    depth_t = rgb_t[[0, 1, 2, 4, 5]] + 0.004  # depth for image 3 is missing: that image is dropped
    gt_t = 100 + np.arange(0, 0.3, 0.01)
    root = _tum_folder(tmp_path / "rgbd_dataset_freiburg1_test", rgb_t, depth_t, gt_t)
    src = open_capture(root)
    assert src.format == "tum" and len(src) == 5
    np.testing.assert_allclose(src.timestamps(), rgb_t[[0, 1, 2, 4, 5]])
    np.testing.assert_allclose(src.meta(0).K_rgb[[0, 1, 0, 1], [0, 1, 2, 2]], [517.3, 516.5, 318.6, 255.3])
    frame = src.read(3)  # rgb image 4 with depth 3 (value 1.3 m)
    np.testing.assert_allclose(frame.depth, 1.3, rtol=1e-6)
    np.testing.assert_array_equal(frame.rgb, ramp_rgb(4))
    T = frame.reference_pose
    np.testing.assert_allclose(T[:3, 3], [rgb_t[4] - 100, 0, 0], atol=0.006)  # nearest gt within 5 ms
    np.testing.assert_allclose(T[:3, 0], [0, 1, 0], atol=1e-9)


def test_generic_png_and_npy(generic_folder, tmp_path):
    src = open_capture(generic_folder)
    assert src.format == "generic" and len(src) == 12 and src.fps == pytest.approx(30)
    frame = src.read(4)
    np.testing.assert_allclose(frame.depth, 1.04, rtol=1e-6)
    np.testing.assert_array_equal(frame.rgb, ramp_rgb(4))
    np.testing.assert_allclose(frame.K_rgb, [[30, 0, 15.5], [0, 31, 11.5], [0, 0, 1]])
    # npy in metres, NaN as invalid, own timestamps
    npy = tmp_path / "npy"
    for i in range(3):
        write_rgb(npy / "rgb" / f"{i}.jpg", ramp_rgb(i))
        d = np.full((24, 32), 2.5, np.float32)
        d[0, 0] = np.nan
        (npy / "depth").mkdir(exist_ok=True)
        np.save(npy / "depth" / f"{i}.npy", d)
    (npy / "intrinsics.yaml").write_text("fx: 30\nfy: 30\ncx: 16\ncy: 12\n")
    (npy / "timestamps.txt").write_text("0.0\n0.25\n0.5\n")
    src = open_capture(npy)
    frame = src.read(2)
    assert frame.timestamp == 0.5 and frame.depth[0, 0] == 0 and frame.depth[5, 5] == pytest.approx(2.5)


def test_nearest_time_matches_a_single_reference_and_refuses_far_ones():
    assert nearest(np.array([1.0]), np.array([1.0]), 0.02).tolist() == [0]  # one reference time is enough
    assert nearest(np.array([0.99, 1.5, 2.01, 5.0]), np.array([1.0, 2.0]), 0.02).tolist() == [0, -1, 1, -1]
    assert nearest(np.array([1.0]), np.array([]), 0.02).tolist() == [-1]
