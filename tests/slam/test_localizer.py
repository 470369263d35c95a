"""The neural localizer: trained on a tiny synthetic walkthrough, it places the walkthrough's held-out
frames far better than the best constant prediction, and the other days' frames (other light, moved
furniture) better in rotation; its scan renders agree with the ground truth; a trained localizer
round-trips through bytes."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
import torch
from pydantic import ValidationError
from support import assert_same_localizer

from a2s_slam.capture import open_capture
from a2s_slam.config import config_hash
from a2s_slam.features import backend_hash_exclude
from a2s_slam.geometry import rotation_angle, scale_intrinsics
from a2s_slam.localizer import (
    Localizer,
    LocalizerConfig,
    _window,
    evenly_spaced,
    kabsch,
    pose_from_depth_coordinates,
    rigid_covariance,
    train_localizer,
    training_precision,
)
from a2s_slam.localizer_views import (
    ScanRenderer,
    camera_rays,
    cell_centres,
    fuse_scan,
    look_rotation,
    training_views,
)
from a2s_slam.pointcloud import transform
from a2s_slam.synth.generate import generate
from a2s_slam.synth.presets import get_preset

# 128-px images: maps of 12 x 16 cells, within the default train_window, so trained whole (as measured below)
TINY = LocalizerConfig(width=128, renders=400, calibration_renders=0, epochs=40, copies=2)


def frames_of(folder):
    src = open_capture(folder)
    truth = np.load(folder / "ground_truth.npz")["T_world_cam"]
    out = []
    for i in range(len(src)):
        m = src.meta(i)
        out.append((src.read_rgb(i).decode(), truth[i], src.read_depth(i), m.K_rgb, m.K_depth))
    return out


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """(walkthrough training frames, its held-out frames, the other videos' frames,
    model -> localizer trained on the training frames). Held out: frames 10-19 and 40-49 of 60."""
    root = tmp_path_factory.mktemp("tiny-localizer")
    generate(get_preset("tiny", walkthrough_frames=60), root, seed=0)
    folders = sorted(p for p in root.iterdir() if p.is_dir())
    walkthrough = frames_of(folders[0])
    walk = [f for i, f in enumerate(walkthrough) if (i // 10) % 3 != 1]
    held = [f for i, f in enumerate(walkthrough) if (i // 10) % 3 == 1]
    others = [f for folder in folders[1:] for f in frames_of(folder)]
    trained = {}

    def localizer(model):
        if model not in trained:
            trained[model] = train_localizer(walk, np.array([0.0, 0.0, 1.0]), TINY.model_copy(update={"model": model}))
        return trained[model]
    return walk, held, others, localizer


def errors(T, frames, per_frame=False):
    t = np.array([np.linalg.norm(T[k][:3, 3] - f[1][:3, 3]) for k, f in enumerate(frames)])
    r = np.array([np.degrees(rotation_angle(T[k][:3, :3].T @ f[1][:3, :3])) for k, f in enumerate(frames)])
    return (t, r) if per_frame else (np.median(t), np.median(r))


def constant_prediction(walk, frames):
    """The best constant guess from the training poses: their mean position and chordal mean rotation."""
    T = np.eye(4)
    T[:3, 3] = np.mean([f[1][:3, 3] for f in walk], 0)
    U, _, Vt = np.linalg.svd(np.sum([f[1][:3, :3] for f in walk], 0))
    T[:3, :3] = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    return errors([T] * len(frames), frames)


def placed(loc, frames):
    """Median translation (m) and rotation (deg) errors, a frame ``loc`` finds no pose for counting as
    infinitely wrong (so the medians are finite only if it places at least half the frames)."""
    pred = loc.predict([f[0] for f in frames], [f[3] for f in frames])
    found = np.isfinite(pred.T_world_cam).all(axis=(1, 2))
    assert (pred.sigma_trans[found] > 0).all() and np.isfinite(pred.information).all()
    T = np.where(found[:, None, None], pred.T_world_cam, np.eye(4))
    t, r = errors(T, frames, per_frame=True)
    return np.median(np.where(found, t, np.inf)), np.median(np.where(found, r, np.inf))


# Measured on this world (2026-12-18, renders at σ 0.5 m, 1 torch thread, this CPU: seeds 0-3 of each
# head trained in bfloat16, which precision auto picks here, and in float32), as fractions of the
# constant prediction's median error: held-out walkthrough frames 0.23-0.59 in translation (the
# absolute head's seed 2 at 0.59) and 0.07-0.36 in rotation; the other days' frames 0.31-0.63 in
# rotation but 0.73-0.98 in translation. On this world (96 x 72 images, repeating wallpaper, other
# days' views mostly of wall and floor) neither head places other days' frames reliably closer than
# the constant guess, so the test does not claim it (an earlier version did, at 0.8, and passed or
# failed by the CPU's floating-point rounding).
# Measured again on 2026-12-21 on an AMD EPYC without bf16 (so float32; 1 thread; seeds 0-3): held-out
# 0.22-0.47 in translation and 0.11-0.32 in rotation; the absolute head's other days 0.45-0.56 in
# rotation; the depth fit 3-9 frames placed at 0.09-0.21 / 0.05-0.08. Cheaper budgets lose these
# margins at one of the first seeds tried: 20 epochs put the absolute head's seed 1 at 0.64 in
# translation; the depth fit placed 0 or 1 frames with 20 or 30 epochs (seed 0 or 1), 20 epochs at lr
# 3e-3 (seed 0), 200 renders (seed 1), head width 64 (each of seeds 0-3) and 96-px images (seed 0); and
# (2026-12-24, at 2 threads unless said) head width 96 (the depth fit placed 1 frame at seeds 1 and 3; at
# 1 thread seed 1's held-out translation was 0.62), training windows of 8 x 12 cells (1 frame at seed 0)
# and, at 1 thread, 30 epochs (0 frames at seeds 0 and 1; with 20 agreeing cells instead of 30, 4 and 0).
# The test itself trains at the config's 2 threads, which round differently from 1 (the seeds' spread
# covers it). This test is the largest part of `make test`, and its training is what it tests, so it
# keeps this budget.
# All of the above is at the learning rate of 1e-3. Since 2026-12-25 the default is 4e-3 (better on
# 7-Scenes by 10 cm from the image). With it (2026-12-25, 1 thread, float32) seeds 1 and 2 of the
# coordinates head: held-out 0.30 / 0.16 in translation, 0.11 / 0.07 in rotation, the depth fit 4 / 7
# frames at 0.12 / 0.05 and 0.05 / 0.04, other days 0.42 / 0.30 in rotation; later (float32 forced on a CPU
# with AVX-512 bf16) seed 3 0.22 / 0.10, 5 frames at 0.09 / 0.05, other days 0.43, and the absolute head's
# seeds 1-3 held-out 0.36 / 0.30, 0.39 / 0.17, 0.26 / 0.13, other days 0.43 / 0.31 / 0.35. In bfloat16 (that
# CPU, where auto picks it; 1 thread): seed 3 0.35 / 0.12, 5 frames at 0.09 / 0.05, other days 0.40; seed 0
# 0.24 / 0.10, 5 frames at 0.08 / 0.02, other days 0.61 (the closest margin, against 0.7); the absolute
# head's seeds 1-3 held-out 0.29 / 0.26, 0.43 / 0.13, 0.27 / 0.12, other days 0.55 / 0.44 / 0.33.
@pytest.mark.parametrize("model", ["absolute", "coordinates"])
def test_tiny_localizer_beats_a_constant_prediction(tiny, model):
    walk, held, others, localizer = tiny
    loc = localizer(model)
    t, r = placed(loc, held)
    t0, r0 = constant_prediction(walk, held)
    assert t < 0.6 * t0 and r < 0.5 * r0, (t, r, t0, r0)
    if model == "coordinates":  # with depth: a pose only where 30 cells agree with it within 10 cm,
        # and those poses far better than PnP's. Seeds 0-3 on this world, both precisions: 2-8 of the 20
        # held-out frames placed, at 0.10-0.22 of the constant's translation error and 0.04-0.09 of its
        # rotation error (PnP: 0.23-0.51 and 0.07-0.22 on all of them)
        pred = loc.predict([f[0] for f in held], [f[3] for f in held], [f[2] for f in held], [f[4] for f in held])
        found = np.isfinite(pred.T_world_cam).all(axis=(1, 2))
        assert found.sum() >= 2 and (pred.depth_fit == found).all()
        t, r = errors(pred.T_world_cam[found], [f for f, ok in zip(held, found) if ok])
        assert t < 0.3 * t0 and r < 0.25 * r0, (t, r, t0, r0)
    t, r = placed(loc, others)
    t0, r0 = constant_prediction(walk, others)
    assert r < 0.7 * r0, (t, r, t0, r0)
    assert loc.stats["renders"] == TINY.renders and loc.stats["views"] == TINY.copies * (len(walk) + TINY.renders)


def test_a_localizer_round_trips_through_bytes(tiny):
    _, _, others, localizer = tiny
    loc = localizer("coordinates")
    again = Localizer.from_bytes(loc.to_bytes())
    assert_same_localizer(again, loc)
    rgbs, Ks = [f[0] for f in others[:5]], [f[3] for f in others[:5]]
    np.testing.assert_allclose(again.predict(rgbs, Ks).T_world_cam, loc.predict(rgbs, Ks).T_world_cam, atol=1e-9)


def test_a_trained_localizer_is_cached_under_what_changes_its_training():
    base = LocalizerConfig()
    assert base.model_copy(update={"use_depth": False, "torch_threads": 1, "prior_sigma_floor_m": 0.2,
                                   "prior_sigma_floor_deg": 5.0}).training_hash() == base.training_hash()
    # caches made before the floors left the key keep theirs (the key as it was computed then)
    then = base.model_copy(update={"use_depth": True, "torch_threads": 2, "precision": training_precision(base)})
    assert base.training_hash() == config_hash(then, backend_hash_exclude(base.backend))
    for change in ({"position_sigma": base.position_sigma + 0.25}, {"seed": base.seed + 1},
                   {"pnp_reprojection_px": base.pnp_reprojection_px + 2}, {"epochs": base.epochs - 1}):
        assert base.model_copy(update=change).training_hash() != base.training_hash(), change
    # the precision counts as what it resolves to on this CPU: auto and its resolution share a cache
    resolved = training_precision(base)
    assert resolved in ("float32", "bfloat16")
    assert base.model_copy(update={"precision": resolved}).training_hash() == base.training_hash()
    assert LocalizerConfig(precision="float32").training_hash() != LocalizerConfig(precision="bfloat16").training_hash()


def test_a_training_window_is_a_random_part_of_the_map_at_most_its_size():
    gen = torch.Generator().manual_seed(0)
    starts = set()
    for _ in range(200):
        rows, cols = _window((24, 32), (16, 24), gen)
        assert (rows.stop - rows.start, cols.stop - cols.start) == (16, 24)
        assert 0 <= rows.start and rows.stop <= 24 and 0 <= cols.start and cols.stop <= 32
        starts.add((rows.start, cols.start))
    assert len(starts) > 50 and {a for a, _ in starts} == {b for _, b in starts} == set(range(9))  # of 9 x 9
    assert _window((12, 16), (16, 24), gen) == (slice(0, 12), slice(0, 16))  # a smaller map: all of it
    assert _window((24, 32), None, gen) == (slice(None), slice(None))
    with pytest.raises(ValidationError, match="at least one cell"):
        LocalizerConfig(train_window=(0, 8))
    hashes = {LocalizerConfig(train_window=w).training_hash() for w in [(12, 16), (16, 24), None]}
    assert len(hashes) == 3


def test_training_steps_see_windows_of_the_maps_and_predictions_whole_ones(tiny, monkeypatch):
    import a2s_slam.localizer as localizer
    walk, _, others, _ = tiny
    shapes, make = [], localizer.make_head

    def spied(config, channels):
        head = make(config, channels)
        head.register_forward_pre_hook(lambda module, args: shapes.append((module.training, tuple(args[0].shape[2:]))))
        return head
    monkeypatch.setattr(localizer, "make_head", spied)
    config = LocalizerConfig(width=256, renders=8, calibration_renders=0, epochs=2, copies=1, batch_size=8)
    loc = train_localizer(walk[:16], np.array([0.0, 0.0, 1.0]), config)  # 256 x 192 px: maps of 24 x 32 cells
    loc.predict([f[0] for f in others[:2]], [f[3] for f in others[:2]])
    assert {s for training, s in shapes if training} == {(16, 24)}
    assert {s for training, s in shapes if not training} == {(24, 32)}


def test_scan_renders_see_the_walkthrough_depth(tiny):
    """The fused scan ray cast from a walkthrough camera gives that frame's depth back (to about the
    TSDF's voxel), so the renders' poses are true labels."""
    walk, _, _, _ = tiny
    renderer = ScanRenderer(fuse_scan(walk[::2], 5.0, 0.02, 320))
    _, T, depth, _, K_depth = walk[10]
    size = (depth.shape[1], depth.shape[0])
    _, rendered = renderer.render(T, K_depth, size)
    both = (rendered > 0) & (depth > 0)
    assert both.mean() > 0.8  # of 94 % with depth (96 x 72 pixels: the scan has holes at grazing angles)
    assert np.median(np.abs(rendered[both] - depth[both])) < 0.03  # about a voxel (4.7 cm here)


def test_calibration_views_are_apart_and_seen_through_the_cameras_intrinsics(tiny):
    """The held-out renders that calibrate σ are not trained on and not cropped: their cell
    coordinates project back onto the cells' centres with the camera's K (a crop moves them)."""
    walk, _, _, _ = tiny
    images, poses, coords, stats, (h_images, h_poses, h_coords) = training_views(
        walk, np.array([0.0, 0.0, 1.0]), TINY.model_copy(update={"renders": 40}), held=10)
    assert len(h_images) == stats["held_renders"] == 10 and stats["renders"] == 30
    assert not any(np.allclose(T, P) for T in h_poses for P in poses)
    size = (images.shape[2], images.shape[1])
    K = scale_intrinsics(walk[0][3], (walk[0][0].shape[1], walk[0][0].shape[0]), size)
    centres = cell_centres(size)

    def offsets(T, X):  # pixels between each cell's centre and where its coordinate projects
        x = transform(np.linalg.inv(T), X.reshape(-1, 3)) @ K.T
        ok = np.isfinite(x).all(1) & (x[:, 2] > 0)
        return np.linalg.norm(x[ok, :2] / x[ok, 2:] - centres.reshape(-1, 2)[ok], axis=1)
    assert max(np.median(offsets(T, X)) for T, X in zip(h_poses, h_coords)) < 0.01
    renders = range(len(walk), len(walk) + stats["renders"])  # first copy's renders: augmented
    assert np.median([np.median(offsets(poses[i], coords[i])) for i in renders]) > 2.0  # about 6 px here


def test_look_rotation_is_a_right_handed_camera_with_up_at_the_top():
    R = look_rotation(np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), 0.0)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(R[:, 2], [1, 0, 0], atol=1e-12)  # looks along +x
    np.testing.assert_allclose(R[:, 1], [0, 0, -1], atol=1e-12)  # image y (down) is world -z
    K = scale_intrinsics(np.array([[100.0, 0, 49.5], [0, 100, 29.5], [0, 0, 1]]), (100, 60), (200, 120))
    np.testing.assert_allclose(K[:2, 2], [99.5, 59.5])  # pixel centres stay pixel centres


def test_a_rigid_fit_to_depth_finds_the_pose_through_half_outliers_with_a_true_covariance():
    """The RGB-D solver: cells' depth points against their predicted coordinates, 3 cm noise on half
    of them and the other half metres off. RANSAC + least squares recovers the pose, and the stated
    covariance matches the spread of least-squares fits over fresh noise."""
    rng = np.random.default_rng(1)
    K = np.array([[200.0, 0, 127.5], [0, 200, 95.5], [0, 0, 1]])
    rays = camera_rays(K, (256, 192))[4::8, 4::8]
    z = rng.uniform(1, 3, rays.shape[:2])
    z[:3] = 0  # no depth on three rows of cells
    T = gtsam.Pose3.Expmap(np.array([0.1, -0.2, 0.3, 1.0, 2.0, 0.5])).matrix()
    P = (rays * z[..., None]).reshape(-1, 3)
    X = transform(T, P) + rng.normal(0, 0.03, P.shape)
    wrong = rng.random(len(X)) < 0.5
    X[wrong] += rng.normal(0, 1.0, (wrong.sum(), 3))
    T_fit, _, inliers = pose_from_depth_coordinates(X.reshape(rays.shape), rays, z, LocalizerConfig())
    assert np.linalg.norm(T_fit[:3, 3] - T[:3, 3]) < 0.01 and rotation_angle(T[:3, :3].T @ T_fit[:3, :3]) < 0.005
    valid = (z > 0).ravel()
    assert 0.4 * valid.sum() < inliers < 0.6 * valid.sum()
    fits = [gtsam.Pose3.Logmap(gtsam.Pose3(np.linalg.inv(T) @ kabsch(
        P[valid], transform(T, P[valid]) + rng.normal(0, 0.03, (valid.sum(), 3))))) for _ in range(200)]
    clean = transform(T, P[valid]) + rng.normal(0, 0.03, (valid.sum(), 3))
    stated = np.sqrt(np.diag(rigid_covariance(T, P[valid], clean)))
    np.testing.assert_allclose(stated, np.std(fits, axis=0), rtol=0.25)
    assert pose_from_depth_coordinates(X.reshape(rays.shape), rays, np.zeros_like(z), LocalizerConfig())[0] is None


def test_walkthrough_frames_are_subsampled_evenly_to_max_frames():
    idx = evenly_spaced(500, 300)  # a 500-frame walkthrough trains on 300 frames, first and last included
    assert len(idx) == 300 and idx[0] == 0 and idx[-1] == 499 and set(np.diff(idx)) == {1, 2}
    assert list(evenly_spaced(4, 300)) == [0, 1, 2, 3]
