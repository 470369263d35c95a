"""Both feature backends (XFeat, COLMAP's SIFT through pycolmap) verify a real 7-Scenes loop pair:
matches -> PnP -> ICP give the reference's relative pose."""

from __future__ import annotations

import numpy as np
import pytest
from support import SEVENSCENES, need

from a2s_slam.capture import open_capture
from a2s_slam.features import FeatureConfig, extract
from a2s_slam.geometry import pose_difference
from a2s_slam.loops import Keyframe, LoopConfig, lift, verify
from a2s_slam.odometry import OdometryConfig, frame_points


def real_pair(backend: str = "xfeat"):
    """Keyframes of 7-Scenes source frames 0 and 30 (1 s apart) and the two frames."""
    source = open_capture(need(SEVENSCENES))
    config = FeatureConfig(backend=backend)
    frames = [source.read(i) for i in (0, 15)]
    return [Keyframe(k, "kitchen", k, extract(f.rgb, config), frame_points(f.depth, f.K_depth, OdometryConfig()),
                     f.K_rgb, f.K_depth, f.depth) for k, f in enumerate(frames)], frames


@pytest.mark.parametrize("backend", ["xfeat", "sift"])
def test_backend_verifies_a_real_pair(backend):
    kfs, frames = real_pair(backend)
    assert kfs[0].features.descriptors.shape[1] == (64 if backend == "xfeat" else 128)
    np.testing.assert_allclose(np.linalg.norm(kfs[0].features.descriptors, axis=1), 1, atol=1e-5)
    v = verify(kfs[0], kfs[1], LoopConfig())
    assert v.ok, v.reason
    assert v.stats["pnp_inliers"] >= 30
    Ta, Tb = (f.reference_pose for f in frames)
    metres, degrees = pose_difference(np.linalg.inv(Ta) @ Tb, v.T_ab)
    assert metres < 0.03 and degrees < 1.0


def test_an_unknown_backend_is_an_error_naming_the_key(tmp_path):
    from a2s_slam.config import load_config
    from a2s_slam.errors import A2SError
    from a2s_slam.pipeline import RegisterConfig
    with pytest.raises(A2SError, match="features.backend"):
        load_config(RegisterConfig, None, ["features.backend=orb"])


def test_lift_reads_depth_along_the_colour_cameras_ray():
    K_depth = np.array([[585.0, 0, 320], [0, 585, 240], [0, 0, 1]])
    K_rgb = np.array([[525.0, 0, 320], [0, 525, 240], [0, 0, 1]])
    depth = np.zeros((480, 640))
    depth[240, 320 + 117] = 2.0  # the depth pixel 117 px right of centre: ray x = 0.2
    X, valid = lift(np.array([[320 + 105.0, 240], [320 + 117.0, 240]]), depth, K_rgb, K_depth)
    assert valid.tolist() == [True, False]  # colour 105 px right (525 * 0.2) meets it; 117 px does not
    np.testing.assert_allclose(X[0], [0.4, 0.0, 2.0])


def test_what_enters_the_graph_is_what_the_gates_checked():
    kfs, _ = real_pair()
    v = verify(kfs[0], kfs[1], LoopConfig())
    assert v.ok and v.stats["icp_correction_deg"] > 0.2  # the refined pose, checked again at the coarse gates:
    assert v.stats["refined_fitness"] >= 0.5 and v.stats["refined_rmse"] <= 0.04
    # a turn the rotation gate does not allow
    turned = verify(kfs[0], kfs[1], LoopConfig(max_icp_correction_deg=0.5 * v.stats["icp_correction_deg"]))
    assert not turned.ok and turned.reason.startswith("ICP turned far from PnP")
    # a bound that the coarse ICP meets but the refined pose (fitted to the finer clouds) does not
    coarse, fine = v.stats["icp_rmse"], v.stats["refined_rmse"]
    assert fine > coarse  # at the coarse clouds' 8 cm, the pose fitted to the 1 cm clouds is a little looser
    looser = verify(kfs[0], kfs[1], LoopConfig(max_icp_rmse=0.5 * (coarse + fine)))
    assert not looser.ok and looser.reason.startswith("the refined pose fits too loosely")


def test_the_pnp_seed_changes_ransacs_draw_not_the_verified_pose():
    kfs, _ = real_pair()
    runs = [verify(kfs[0], kfs[1], LoopConfig(pnp_seed=seed)) for seed in range(4)]
    assert all(v.ok for v in runs)
    assert len({v.stats["pnp_inliers"] for v in runs}) > 1  # the seed reaches RANSAC (328 and 330 inliers)
    for v in runs[1:]:  # and ICP takes every draw's pose to the same loop
        assert np.abs(v.T_ab - runs[0].T_ab).max() < 1e-3


def test_the_refinement_stops_at_the_configured_tolerance():
    """Open3D's default tolerance (1e-6) and the loops' 1e-4 end at the same loop on a real pair, one
    that stops after the first iteration does not. Measured: 1e-16 m apart, and 1.1 mm."""
    kfs, _ = real_pair()
    runs = {tol: verify(kfs[0], kfs[1], LoopConfig(icp_refine_tolerance=tol)) for tol in (1e-6, 1e-4, 0.9)}
    assert all(v.ok for v in runs.values())
    apart = {tol: np.linalg.norm(v.T_ab[:3, 3] - runs[1e-6].T_ab[:3, 3]) for tol, v in runs.items()}
    assert apart[1e-4] < 1e-4 and apart[0.9] > 5e-4, apart
