"""Registration accuracy against reference poses: ATE after one rigid alignment, per-video errors; and
without a reference, how well the depth of overlapping frame pairs agrees under a set of poses.

Reference poses come from the workspace (captures that carry them, e.g. 7-Scenes pose files) or
from a folder given by the user: ``<video>.txt`` in TUM format (``timestamp tx ty tz qx qy qz qw``,
matched to the frames' source timestamps) or the synthetic world's ``<video>/ground_truth.npz``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d

from a2s_slam.capture.formats.tum import nearest, read_list
from a2s_slam.capture.workspace import Workspace
from a2s_slam.errors import A2SError
from a2s_slam.geometry import pose_from_quat_trans, project_to_so3, rotation_angle
from a2s_slam.pointcloud import o3d_cloud, overlap, points_from_depth, transform
from a2s_slam.registration_store import load_registration


def align(est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """One rigid transform A taking the estimated camera poses onto the reference: its rotation from the
    orientations (the chordal mean of R_ref R_estᵀ), its translation then the positions' least-squares
    fit. This is not the positions' own least-squares alignment (Horn / Umeyama, what evo and the TUM
    benchmark use): that one leaves the tilt to how far the positions leave a plane, so a short
    hand-held capture at one height is tilted by its position noise (two 2-s 7-Scenes clips: 8-10°
    of rotation error against under 3° with this one, the positions' ATE 1.8 cm). On well spread
    paths the two agree closely (7-Scenes, 4 videos: ATE 3.84 cm here, 3.71 cm by evo)."""
    R = project_to_so3(sum(r[:3, :3] @ e[:3, :3].T for e, r in zip(est, ref)))
    A = np.eye(4)
    A[:3, :3] = R
    A[:3, 3] = (ref[:, :3, 3] - est[:, :3, 3] @ R.T).mean(0)
    return A


def reference_poses(ws: Workspace, name: str, folder: Path | None) -> np.ndarray:
    """(N, 4, 4) reference T_world_cam for every stored frame of ``name`` (NaN where there is none), each
    rotation the nearest orthonormal one (a user's reference, or 7-Scenes poses ingested before its adapter
    did this, may be orthonormal only to 1e-4, which is worth up to a degree in a trace-based angle)."""
    video = ws.video(name)
    out = video.poses("reference") if folder is None else _reference_from_folder(video, name, folder)
    ok = np.isfinite(out).all(axis=(1, 2))
    out[ok, :3, :3] = [project_to_so3(R) for R in out[ok, :3, :3]]
    return out


def _reference_from_folder(video, name: str, folder: Path) -> np.ndarray:
    out = np.full((len(video), 4, 4), np.nan)
    if (folder / name / "ground_truth.npz").is_file():
        gt = np.load(folder / name / "ground_truth.npz")["T_world_cam"]
        idx = video.source_indices
        ok = idx < len(gt)
        out[ok] = gt[idx[ok]]
    elif (folder / f"{name}.txt").is_file():
        rows = np.array(read_list(folder / f"{name}.txt", 8), dtype=np.float64).reshape(-1, 8)
        rows = rows[np.argsort(rows[:, 0], kind="stable")]  # nearest() needs its times sorted
        j = nearest(video.timestamps, rows[:, 0], 0.02)
        for k, r in enumerate(j):
            if r >= 0:
                out[k] = pose_from_quat_trans(rows[r, 4:8], rows[r, 1:4])
    else:
        raise A2SError(f"{folder}: no reference for video '{name}' (expected {name}.txt in TUM format or "
                       f"{name}/ground_truth.npz)")
    return out


def registration_errors(ws: Workspace, folder: Path | None = None, videos: list[str] | None = None) -> dict:
    """ATE RMSE (m) over every registered frame with a reference, after one alignment for all videos
    (or only those named in ``videos``), and each video's mean translation (m) and rotation (deg) error."""
    regs = {n: r for n, r in load_registration(ws).items() if videos is None or n in videos}
    est, ref, owner = [], [], []
    for name, reg in regs.items():
        if reg.state != "registered":
            continue
        r = reference_poses(ws, name, folder)
        ok = np.isfinite(reg.T_world_cam).all(axis=(1, 2)) & np.isfinite(r).all(axis=(1, 2))
        est.append(reg.T_world_cam[ok])
        ref.append(r[ok])
        owner += [name] * int(ok.sum())
    if not owner:
        raise A2SError(f"{ws.path}: no registered frame has a reference pose to compare with")
    est, ref, owner = np.concatenate(est), np.concatenate(ref), np.array(owner)
    A = align(est, ref)
    aligned = np.einsum("ij,njk->nik", A, est)
    trans = np.linalg.norm(aligned[:, :3, 3] - ref[:, :3, 3], axis=1)
    rot = np.degrees([rotation_angle(a[:3, :3].T @ r[:3, :3]) for a, r in zip(aligned, ref)])
    videos = {n: {"frames": int((owner == n).sum()), "translation_m": float(trans[owner == n].mean()),
                  "rotation_deg": float(rot[owner == n].mean())} for n in dict.fromkeys(owner)}
    for name, reg in regs.items():
        if reg.state != "registered":
            videos[name] = {"frames": 0, "state": reg.state, "reason": reg.reason}
    # How far our z axis (up) and floor height are from the reference's (meaningful for z-up references)
    tilt = float(np.degrees(np.arccos(np.clip(A[2, 2], -1, 1))))
    return {"ate_rmse_m": float(np.sqrt((trans**2).mean())), "frames": len(owner), "videos": videos,
            "alignment": A.tolist(), "up_tilt_deg": tilt, "z_offset_m": float(A[2, 3])}


def _frame_cloud(ws: Workspace, name: str, index: int, voxel: float):
    frame = ws.video(name).read(index)
    return o3d_cloud(points_from_depth(frame.depth, frame.K_depth, 4, 0.1, 5.0)).voxel_down_sample(voxel)


def overlapping_pairs(ws: Workspace, pose_sets: list[dict[str, np.ndarray]], count: int, seed: int = 0,
                      min_overlap: float = 0.3, skip: set | None = None) -> list[tuple[str, int, str, int]]:
    """Random frame pairs (any videos; within a video at least 10 frames apart) whose depth overlaps by
    ``min_overlap`` (voxels of 10 cm) under every set of poses given, so that no set is favoured;
    pairs in ``skip`` ((video, index, video, index)) are left out."""
    rng = np.random.default_rng(seed)
    frames = [(n, k) for n in pose_sets[0] for k in range(len(pose_sets[0][n]))
              if all(np.isfinite(p[n][k]).all() for p in pose_sets)]
    points: dict = {}
    out: list = []
    for _ in range(50 * count):
        if len(out) == count or len(frames) < 2:
            break
        (na, ka), (nb, kb) = (frames[i] for i in rng.choice(len(frames), 2, replace=False))
        if (na == nb and abs(ka - kb) < 10) or (na, ka, nb, kb) in (skip or set()):
            continue
        for f in ((na, ka), (nb, kb)):
            if f not in points:
                frame = ws.video(f[0]).read(f[1])
                points[f] = points_from_depth(frame.depth, frame.K_depth, 8, 0.1, 5.0)
        if all(overlap(transform(p[na][ka], points[na, ka]), transform(p[nb][kb], points[nb, kb]), 0.1) >= min_overlap
               for p in pose_sets):
            out.append((na, ka, nb, kb))
    return out


def depth_consistency(ws: Workspace, poses: dict[str, np.ndarray], pairs: list[tuple[str, int, str, int]],
                      voxel: float = 0.01, max_distance: float = 0.02) -> dict:
    """How well the depth of frame pairs agrees under ``poses`` (no reference needed): the mean fraction of
    b's points within ``max_distance`` of a's points (fitness) and the mean RMSE of those distances over
    the pairs that have any (Open3D gives a pair with none an RMSE of 0)."""
    clouds: dict = {}
    fitness, rmse = [], []
    for na, ka, nb, kb in pairs:
        for f in ((na, ka), (nb, kb)):
            if f not in clouds:
                clouds[f] = _frame_cloud(ws, f[0], f[1], voxel)
        T_ab = np.linalg.inv(poses[na][ka]) @ poses[nb][kb]
        r = o3d.pipelines.registration.evaluate_registration(clouds[nb, kb], clouds[na, ka], max_distance, T_ab)
        fitness.append(r.fitness)
        if r.fitness > 0:
            rmse.append(r.inlier_rmse)
    return {"pairs": len(pairs), "fitness": float(np.mean(fitness)) if pairs else float("nan"),
            "rmse_m": float(np.mean(rmse)) if rmse else float("nan"), "per_pair_fitness": fitness}
