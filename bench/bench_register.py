"""Registration of 7-Scenes RedKitchen cut into 4 videos, against its ground truth.

The 500 frames (every 2nd of 0-998) are cut into 4 contiguous videos of 125 source frames
(symlinks; the pose files are read only as reference poses, never by the pipeline), ingested at
10 fps and registered with the default config. Beside it, in the same run, the baseline "odometry
alone": each video's own odometry started at the identity (what the videos give without
registration), evaluated the same way (one rigid alignment of all frames to the ground truth).

    python bench/bench_register.py [--rgb-focal F] [--set KEY=VALUE ...] [--tag NAME]
        # --rgb-focal: the colour camera's focal length (default 525; 0: the depth camera's 585 for both)
        # writes bench/results/register_7scenes[-NAME].json
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from a2s_slam.capture.workspace import Workspace  # noqa: E402
from a2s_slam.evaluate import align, depth_consistency, overlapping_pairs, registration_errors  # noqa: E402
from a2s_slam.registration_store import CACHE, load_registration  # noqa: E402
from register_common import register_args, register_fresh, result_file  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "7scenes-redkitchen"
WORK = ROOT / "bench" / "work" / "register-7scenes"  # a fresh workspace every run: nothing cached
# the colour camera's focal length, px, written as color-intrinsics.txt beside the videos (7-Scenes ships
# only the depth camera's 585). 525 is what DSAC*'s 7-Scenes setup gives its colour images
# (github.com/vislearn/dsacstar, datasets/setup_7scenes.py), and it fits: the epipolar error of XFeat
# matches under the reference poses is 2.18 px at 525 against 3.43 px at 585 (BENCHMARKS.md)
RGB_FOCAL = 525.0


def cut_videos(work: Path = WORK, rgb_focal: float | None = RGB_FOCAL) -> list[Path]:
    """The 4 videos as folders of symlinks; with ``rgb_focal``, a ``color-intrinsics.txt`` beside them
    gives the colour camera that focal length (the data ships only the depth camera's K)."""
    videos = []
    if rgb_focal:
        (work / "captures").mkdir(parents=True)
        (work / "captures" / "color-intrinsics.txt").write_text(f"{rgb_focal:g} 0 320\n0 {rgb_focal:g} 240\n0 0 1\n")
    for v in range(4):
        d = work / "captures" / f"kitchen{v}"
        d.mkdir(parents=True)
        os.symlink(DATA / "camera-intrinsics.txt", d / "camera-intrinsics.txt")
        for n in range(250 * v, 250 * v + 250, 2):
            for k in ("color.jpg", "depth.png", "pose.txt"):
                os.symlink(DATA / f"frame-{n:06d}.{k}", d / f"frame-{n:06d}.{k}")
        videos.append(d)
    return videos


def odometry_alone(ws: Workspace) -> dict:
    """ATE of the videos' own odometry, each started at the identity, after one rigid alignment, over
    the frames ours is scored on (registered videos, frames with a pose and a reference)."""
    est, ref = [], []
    for name, reg in load_registration(ws).items():
        if reg.state != "registered":
            continue
        cache = sorted((ws.path / CACHE).glob(f"odometry-{name}-*.npz"))[-1]  # this code version's
        r = ws.video(name).poses("reference")
        ok = np.isfinite(reg.T_world_cam).all(axis=(1, 2)) & np.isfinite(r).all(axis=(1, 2))
        est.append(np.load(cache)["T"][ok])
        ref.append(r[ok])
    est, ref = np.concatenate(est), np.concatenate(ref)
    aligned = np.einsum("ij,njk->nik", align(est, ref), est)
    err = np.linalg.norm(aligned[:, :3, 3] - ref[:, :3, 3], axis=1)
    return {"ate_rmse_m": float(np.sqrt((err**2).mean())), "frames": len(err)}


def evo_cross_check(ws: Workspace) -> dict | None:
    """The ATE computed by the `evo` package (Umeyama alignment of positions, no scale, as ours), if installed."""
    try:
        from evo.core import metrics
        from evo.core.trajectory import PosePath3D
    except ImportError:
        return None
    regs = load_registration(ws)
    est = np.concatenate([r.T_world_cam for r in regs.values() if r.state == "registered"])
    ref = np.concatenate([ws.video(n).poses("reference") for n, r in regs.items() if r.state == "registered"])
    ok = np.isfinite(est).all(axis=(1, 2)) & np.isfinite(ref).all(axis=(1, 2))
    ref_path = PosePath3D(poses_se3=list(ref[ok]))
    est_path = PosePath3D(poses_se3=list(est[ok]))
    est_path.align(ref_path)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref_path, est_path))
    return {"ate_rmse_m": float(ape.get_statistic(metrics.StatisticsType.rmse)), "alignment": "umeyama positions"}


def consistency(ws: Workspace, pairs: int = 200) -> dict:
    """Depth agreement of random overlapping frame pairs (not both keyframes, so not graph edges) under our
    poses and under the reference poses: a check of the reference itself."""
    regs = load_registration(ws)
    ours = {n: r.T_world_cam for n, r in regs.items() if r.state == "registered"}
    ref = {n: ws.video(n).poses("reference") for n in ours}
    kf = [(n, int(k)) for n in ours for k in regs[n].keyframes]
    skip = {a + b for a in kf for b in kf}
    chosen = overlapping_pairs(ws, [ours, ref], pairs, skip=skip)
    a, b = depth_consistency(ws, ours, chosen), depth_consistency(ws, ref, chosen)
    better = int(sum(x > y for x, y in zip(a.pop("per_pair_fitness"), b.pop("per_pair_fitness"))))
    return {"ours": a, "reference": b, "ours_better_pairs": better, "max_distance_m": 0.02}


def umeyama(P: np.ndarray, Q: np.ndarray, with_scale: bool):
    """(s, R, t) minimising sum |s R p + t - q|^2 over positions (Umeyama 1991)."""
    mp, mq = P.mean(0), Q.mean(0)
    U, S, Vt = np.linalg.svd((Q - mq).T @ (P - mp) / len(P))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = float((S * np.diag(D)).sum() / (P - mp).var(0).sum()) if with_scale else 1.0
    return s, R, mq - s * R @ mp


def keyframe_ate(P: np.ndarray, Q: np.ndarray, with_scale: bool) -> float:
    s, R, t = umeyama(P, Q, with_scale)
    return float(np.sqrt((np.linalg.norm(s * P @ R.T + t - Q, axis=1) ** 2).mean()))


def sfm_baseline(ws: Workspace) -> dict:
    """pycolmap incremental SfM (SIFT, exhaustive matching, CPU) on our keyframes' colour images, scored
    like ours on the same keyframes: camera-centre ATE after a similarity alignment (SfM has no scale)."""
    import pycolmap
    from PIL import Image

    pycolmap.logging.minloglevel = 2  # warnings and errors only
    regs = load_registration(ws)
    sfm = WORK / "sfm"
    (sfm / "images").mkdir(parents=True)
    names, ref, ours = [], [], []
    for n, r in regs.items():
        video, gt = ws.video(n), ws.video(n).poses("reference")
        for k in r.keyframes.tolist():
            names.append(f"{n}_{k:04d}.png")
            Image.fromarray(video.read(k).rgb).save(sfm / "images" / names[-1])
            ref.append(gt[k, :3, 3])
            ours.append(r.T_world_cam[k, :3, 3])
    K = ws.video(next(iter(regs))).read(0).K_rgb
    t = time.perf_counter()
    db = sfm / "database.db"
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.use_gpu = False
    extraction.sift.max_num_features = 4096
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"  # the colour K we store (--rgb-focal's, or the depth K), refined by BA
    reader.camera_params = ",".join(str(x) for x in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
    pycolmap.extract_features(db, sfm / "images", camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                              extraction_options=extraction, device=pycolmap.Device.cpu)
    matching = pycolmap.FeatureMatchingOptions()
    matching.use_gpu = False
    pycolmap.match_exhaustive(db, matching_options=matching, device=pycolmap.Device.cpu)
    options = pycolmap.IncrementalPipelineOptions()
    options.random_seed = 0
    models = pycolmap.incremental_mapping(db, sfm / "images", sfm / "sparse", options)
    seconds = time.perf_counter() - t
    if not models:
        return {"registered_keyframes": 0, "keyframes": len(names), "seconds": seconds}
    model = max(models.values(), key=lambda m: m.num_reg_images())
    centres = {im.name: im.projection_center() for im in model.images.values() if im.has_pose}
    got = [i for i, nm in enumerate(names) if nm in centres]
    P = np.array([centres[names[i]] for i in got])
    Q, ours_centres = np.array(ref)[got], np.array(ours)[got]
    return {"keyframes": len(names), "registered_keyframes": len(got), "models": len(models), "seconds": seconds,
            "sfm_ate_sim3_m": keyframe_ate(P, Q, True),
            "ours_ate_sim3_m_same_keyframes": keyframe_ate(ours_centres, Q, True),
            "ours_ate_rigid_m_same_keyframes": keyframe_ate(ours_centres, Q, False),
            "sfm_vs_ours_sim3_m": keyframe_ate(P, ours_centres, True)}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--rgb-focal", type=float, default=RGB_FOCAL,
                   help=f"the colour camera's focal length in px (default {RGB_FOCAL:g}; 0: the depth camera's K)")
    config, overrides, tag, args = register_args("kitchen0", p)
    ws, report, seconds = register_fresh(WORK, lambda: cut_videos(WORK, args.rgb_focal), config)
    ours = registration_errors(ws)
    result = {"overrides": overrides, "rgb_focal": args.rgb_focal, "videos": 4, "frames": report["frames"],
              "register_s": seconds,
              "frames_per_second": report["frames"] / seconds, "timings_s": report["timings_s"],
              "edges": report["edges"] | {"verification_failures": None}, "ours": ours,
              "odometry_alone": odometry_alone(ws), "evo": evo_cross_check(ws), "consistency": consistency(ws),
              "sfm": sfm_baseline(ws),
              "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    out = result_file("register_7scenes", tag)
    out.write_text(json.dumps(result, indent=2))
    print(f"ours: ATE {100 * ours['ate_rmse_m']:.1f} cm; odometry alone: "
          f"{100 * result['odometry_alone']['ate_rmse_m']:.1f} cm; {result['frames_per_second']:.1f} frames/s")
    if result["evo"] is not None:
        print(f"evo cross-check (Umeyama on positions): ATE {100 * result['evo']['ate_rmse_m']:.1f} cm")
    c = result["consistency"]
    print(f"depth consistency of {c['ours']['pairs']} overlapping frame pairs (fitness at 2 cm): ours "
          f"{c['ours']['fitness']:.3f}, reference poses {c['reference']['fitness']:.3f}; ours better in "
          f"{c['ours_better_pairs']}")
    sfm = result["sfm"]
    print(f"pycolmap SfM on the same {sfm['keyframes']} keyframes: {sfm['registered_keyframes']} registered"
          + (f", ATE (similarity-aligned) {100 * sfm['sfm_ate_sim3_m']:.1f} cm against ours "
             f"{100 * sfm['ours_ate_sim3_m_same_keyframes']:.1f} cm on the same keyframes, {sfm['seconds']:.0f} s"
             if sfm["registered_keyframes"] else ""))
    for n, v in ours["videos"].items():
        print(f"  {n}: {100 * v.get('translation_m', float('nan')):.1f} cm, "
              f"{v.get('rotation_deg', float('nan')):.2f} deg")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
