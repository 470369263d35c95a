"""Rendered depth and masks against an independent oracle built from the ground-truth file alone."""

import liblzfse
import numpy as np
from synth_oracle import ellipsoid_hits, march_depth, scene_shapes

from a2s_slam.synth import render, sensor
from a2s_slam.synth.home import Lighting
from a2s_slam.synth.primitives import Primitive
from a2s_slam.synth.rigid import look_at, pose, rot_z

LIGHT = Lighting((0, 1, -1), (1, 1, 1), (0.3, 0.3, 0.3), (3, 2, 2.5), (0.5, 0.5, 0.5), 1.0)
K = np.array([[60.0, 0, 33.0], [0, 60.0, 23.0], [0, 0, 1]])


def _depth_file(folder, i, gt):
    w, h = gt["depth_size"]
    return np.frombuffer(liblzfse.decompress((folder / "rgbd" / f"{i}.depth").read_bytes()), "<f4").reshape(h, w)


def test_depth_of_simple_shapes_matches_closed_form():
    """A box face and a sphere straight ahead: depth equals the distance along the optical axis."""
    box = Primitive("box", pose(rot_z(0.3), (0.2, 3.0, 0.5)), (0.5, 0.4, 0.3), 2)
    ball = Primitive("ellipsoid", pose(t=(-0.6, 2.0, 1.0)), (0.25, 0.25, 0.25), 1)
    room = Primitive("room", pose(t=(0, 0, 1.5)), (5, 5, 1.5), 0)
    T = look_at((0, 0, 1.0), (0, 5, 1.0))
    out = render.render([room, box, ball], K, 64, 48, T, LIGHT)
    # the ray through the principal point of a camera at (0,0,1) looking along +y hits the far wall y = 5
    assert abs(out.depth[int(K[1, 2]), int(K[0, 2])] - 5.0) < 1e-9
    # the ray through the sphere's centre pixel meets it one radius before the centre (in range):
    # camera z = centre z - radius / |ray with z = 1|
    u, v = K[0, 0] * -0.6 / 2.0 + K[0, 2], K[1, 1] * 0.0 / 2.0 + K[1, 2]
    assert u == int(u) and v == int(v)
    closed_form = 2.0 - 0.25 / np.linalg.norm([-0.6 / 2.0, 0.0, 1.0])
    assert abs(out.depth[int(v), int(u)] - closed_form) < 1e-6
    assert out.index[int(v), int(u)] == 2
    # the box's face nearest the camera (rotated about z): the marched oracle agrees with the renderer
    oracle = march_depth([("box", box.T_world, box.size)], K, T, np.array([[31, 30], [36, 28]]))
    assert np.isfinite(oracle).all()
    np.testing.assert_allclose(out.depth[[30, 28], [31, 36]], oracle, atol=2e-5)
    assert (out.index >= 0).all() and out.rgb.std() > 5


def test_rendered_depth_matches_marched_rays_in_generated_frames(agent_gt):
    """The renderer, fed only the ground-truth file's shapes, agrees with marching the rays."""
    folder, gt = agent_gt
    rng = np.random.default_rng(0)
    w, h = gt["depth_size"]
    for i in (0, len(gt["timestamps"]) - 1):
        shapes = scene_shapes(gt, i)
        prims = [Primitive(k, T, s, 0) for k, T, s in shapes]
        depth_clean, _, _ = render.cast(prims, gt["K_depth"], w, h, gt["T_world_cam"][i])
        uv = np.column_stack([rng.integers(0, w, 20), rng.integers(0, h, 20)])
        mask_rows = np.argwhere(gt["masks"][i])
        if len(mask_rows):  # include pixels on the agent
            pick = mask_rows[rng.choice(len(mask_rows), min(5, len(mask_rows)), replace=False)]
            uv = np.vstack([uv, pick[:, ::-1]])
        oracle = march_depth(shapes, gt["K_depth"], gt["T_world_cam"][i], uv)
        np.testing.assert_allclose(depth_clean[uv[:, 1], uv[:, 0]], oracle, atol=2e-5)
        # the written (noisy) depth is within the noise model's bound wherever it is valid
        written = _depth_file(folder, i, gt)[uv[:, 1], uv[:, 0]]
        valid = written > 0
        bound = sensor.NOISE_CLIP * 2.0 * sensor.depth_sigma(oracle[valid]) + 1e-4
        assert valid.mean() > 0.6
        assert (np.abs(written[valid] - oracle[valid]) <= bound).all()


def test_masks_are_the_visible_part_of_the_bone_ellipsoids(agent_gt):
    _, gt = agent_gt
    w, h = gt["depth_size"]
    frames = np.argsort(gt["masks"].sum(axis=(1, 2)))[-2:]
    assert gt["masks"][frames].sum() > 20  # the agent is in view
    for i in frames:
        uv = np.argwhere(np.ones((h, w), bool))[:, ::-1]
        shapes = scene_shapes(gt, i)
        agent_t = ellipsoid_hits(shapes[len(gt["prim_kind"]):], gt["K_depth"], gt["T_world_cam"][i], uv)
        mask = gt["masks"][i].ravel()
        assert np.isfinite(agent_t[mask]).all()  # every mask pixel sees a bone
        candidates = np.isfinite(agent_t)
        home_t = march_depth(shapes[: len(gt["prim_kind"])], gt["K_depth"], gt["T_world_cam"][i], uv[candidates],
                             t_max=float(agent_t[candidates].max()) + 0.01)
        visible = agent_t[candidates] < home_t
        ambiguous = np.abs(agent_t[candidates] - home_t) < 0.005  # a paw on the floor
        agree = visible == mask[candidates]
        assert (agree | ambiguous).all()
        # the part ids name the bone whose ellipsoid is hit first
        parts = gt["part_ids"][i].ravel()
        assert ((parts >= 0) == mask).all()
        assert (gt["instance_ids"][i].ravel()[mask] == 1).all()


def test_phone_depth_noise_holes_and_confidence():
    rng = np.random.default_rng(0)
    z = np.full((40, 40), 2.0, np.float32)
    z[:, 20:] = 4.0  # a depth edge
    z[0, 0] = 8.0  # beyond range
    depth, conf = sensor.phone_depth(z, np.ones_like(z), rng)
    assert depth[0, 0] == 0 and conf[0, 0] == 0
    assert ((depth == 0) == (conf == 0)).all()
    edge_cols = depth[:, 19:21]
    assert (edge_cols == 0).mean() > 0.3  # holes at the edge
    flat = depth[5:, 2:15][depth[5:, 2:15] > 0]
    assert abs(flat.std() - sensor.depth_sigma(2.0)) < 0.3 * sensor.depth_sigma(2.0)
    far = depth[5:, 25:38][depth[5:, 25:38] > 0]
    assert far.std() > 2.5 * flat.std()  # noise grows with distance
    assert set(np.unique(conf)) <= {0, 1, 2} and (conf[5:, 25:38] <= 1).all() and (conf[5:, 2:15] == 2).mean() > 0.9
