"""Both feature backends (XFeat, COLMAP's SIFT through pycolmap) verify a real 7-Scenes loop pair:
matches -> PnP -> ICP give the reference's relative pose."""

from __future__ import annotations

import numpy as np
import pytest
from support import SEVENSCENES, need

from a2s_slam.capture import open_capture
from a2s_slam.features import FeatureConfig, extract
from a2s_slam.geometry import project_to_so3, rotation_angle
from a2s_slam.loops import Keyframe, LoopConfig, verify
from a2s_slam.odometry import OdometryConfig, frame_points


@pytest.mark.parametrize("backend", ["xfeat", "sift"])
def test_backend_verifies_a_real_pair(backend):
    source = open_capture(need(SEVENSCENES))
    config = FeatureConfig(backend=backend)
    frames = [source.read(i) for i in (0, 15)]  # source frames 0 and 30: 1 s apart
    kfs = [Keyframe(k, "kitchen", k, extract(f.rgb, config), frame_points(f, OdometryConfig()), f.K_rgb, f.K_depth,
                    f.depth) for k, f in enumerate(frames)]
    assert kfs[0].features.descriptors.shape[1] == (64 if backend == "xfeat" else 128)
    np.testing.assert_allclose(np.linalg.norm(kfs[0].features.descriptors, axis=1), 1, atol=1e-5)
    v = verify(kfs[0], kfs[1], LoopConfig())
    assert v.ok, v.reason
    assert v.stats["pnp_inliers"] >= 30
    Ta, Tb = (f.reference_pose.copy() for f in frames)
    for T in (Ta, Tb):
        T[:3, :3] = project_to_so3(T[:3, :3])
    E = np.linalg.inv(np.linalg.inv(Ta) @ Tb) @ v.T_ab
    assert np.linalg.norm(E[:3, 3]) < 0.03 and np.degrees(rotation_angle(E[:3, :3])) < 1.0


def test_an_unknown_backend_is_an_error_naming_the_key(tmp_path):
    from a2s_slam.config import load_config
    from a2s_slam.errors import A2SError
    from a2s_slam.pipeline import RegisterConfig
    with pytest.raises(A2SError, match="features.backend"):
        load_config(RegisterConfig, None, ["features.backend=orb"])
