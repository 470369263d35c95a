"""The written captures ingest through the Record3D adapter with poses equal to the ground truth."""

import numpy as np
from PIL import Image
from synth_oracle import load_gt

from a2s_slam.capture import open_capture
from a2s_slam.synth.generate import generate
from a2s_slam.synth.presets import get_preset


def _check_video(folder):
    gt = load_gt(folder)
    src = open_capture(folder)
    n = len(gt["timestamps"])
    assert len(src) == n
    for i in range(n):
        frame = src.read(i)
        np.testing.assert_allclose(frame.device_pose, gt["T_world_cam"][i], atol=1e-9)
        assert abs(frame.timestamp - gt["timestamps"][i]) < 1e-9
        np.testing.assert_allclose(frame.K_rgb, gt["K_rgb"], atol=1e-9)
        np.testing.assert_allclose(frame.K_depth, gt["K_depth"], atol=1e-9)
        w, h = gt["depth_size"]
        assert frame.depth.shape == (h, w) and frame.depth.dtype == np.float32
        assert frame.rgb.shape == (gt["rgb_size"][1], gt["rgb_size"][0], 3)
        np.testing.assert_array_equal(frame.rgb, np.asarray(Image.open(folder / "rgbd" / f"{i}.jpg")))
        assert frame.confidence is not None and frame.confidence.shape == (h, w)
        assert ((frame.depth > 0) == (frame.confidence > 0)).all()


def test_every_video_ingests_with_ground_truth_poses(tiny_world, tiny_info):
    for v in tiny_info["videos"]:
        _check_video(tiny_world / v["name"])


def test_depth_at_half_the_rgb_resolution_ingests(tmp_path):
    """Phones give depth smaller than RGB; the synthetic world can too (depth_stride 2)."""
    preset = get_preset("tiny", videos=1, frames=4, walkthrough_frames=2, depth_stride=2)
    generate(preset, tmp_path, seed=1)
    gt = load_gt(tmp_path / "01_day01")
    assert tuple(gt["depth_size"]) == (48, 36) and tuple(gt["rgb_size"]) == (96, 72)
    assert gt["masks"].shape == (4, 36, 48)
    _check_video(tmp_path / "01_day01")
