"""Loop closures: candidate keyframe pairs, and their geometric verification into ICP depth edges.

Candidates come from image retrieval (global XFeat descriptors) and from spatial proximity under
the current estimate. Verification: XFeat matches -> keypoints of frame a lifted to 3-D with its
depth -> PnP RANSAC (poselib) against the 2-D keypoints of frame b -> point-to-plane ICP (Open3D)
on the two depth clouds -> information from the ICP correspondences. Every threshold a pair fails
is recorded as its reason.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import open3d as o3d
import poselib

from a2s_slam.config import StrictModel
from a2s_slam.features import Features, match
from a2s_slam.geometry import pose_difference
from a2s_slam.pointcloud import (
    IcpMethod,
    fit_quality,
    icp_cloud,
    icp_information,
    point_to_plane,
    refine_icp,
)


class LoopConfig(StrictModel):
    proposer_stride: int = 2  # every n-th keyframe of a video proposes candidates (all can be proposed)
    retrieval_top_k: int = 3  # most similar keyframes of other videos proposed per proposing keyframe
    retrieval_top_k_same_video: int = 1  # ... and of its own video (frames far apart in time)
    min_similarity: float = 0.8  # global descriptor cosine similarity
    proximity_radius: float = 0.5  # m: keyframes this close under the current estimate are proposed too
    proximity_angle_deg: float = 45.0  # ... if they also look the same way within this angle
    proximity_top_k: int = 2  # nearest such keyframes proposed per keyframe
    min_frame_gap: int = 30  # within a video, pairs closer in time than this are left to odometry
    min_cossim: float = 0.82  # descriptor similarity of a feature match (mutual nearest neighbours)
    min_matches: int = 40
    pnp_reprojection_px: float = 4.0
    min_pnp_inliers: int = 30
    pnp_seed: int = 0  # PnP RANSAC's seed: runs repeat exactly; other seeds show what a result owes to chance
    icp_voxel: float = 0.04  # m, clouds downsampled for ICP
    icp_max_distance: float = 0.08  # m
    icp_iterations: int = 20
    icp_refine_voxels: list[float] = [0.015]  # m: a verified pose refined at these voxel sizes in turn (max
    # distance 2x) by generalized ICP (plane to plane) or point to plane: on 7-Scenes generalized at 1.5 cm
    # gave 3.4 cm ATE, point to plane at 2 then 1 cm (the default until 2026-12-24) 3.8 cm (BENCHMARKS.md)
    icp_refine_method: IcpMethod = "generalized"
    # the refinement stops once an iteration changes fitness and inlier RMSE by less than this (relative):
    # Open3D's 1e-6 ran every iteration on noisy depth, drifting along surfaces; 1e-4 took the refinement
    # 3.6x less time on the demo and 1.8x less on 7-Scenes, its loops as close to the truth (BENCHMARKS.md)
    icp_refine_tolerance: float = 1e-4
    min_icp_fitness: float = 0.5  # fraction of b's points with a match in a after ICP
    max_icp_rmse: float = 0.04  # m (demo: median 3.2 cm over the pairs that reach ICP, at the 4 cm voxel)
    max_icp_correction: float = 0.25  # m: ICP moving far from its start (PnP, or a localizer seed) means one is wrong
    # ... or turning far from it (verified loops turn at most 3.1 deg on 7-Scenes, 12.7 on the synthetic
    # demo; of the demo's 53 pairs the 0.25 m gate rejects, one turned more than 20)
    max_icp_correction_deg: float = 20.0
    point_sigma: float = 0.02
    effective_points: float = 100.0
    # a loop's information from its ICP correspondences: point to point (Open3D's, the same in every
    # direction) or point to plane (one residual along each normal: a direction the geometry leaves free,
    # along a flat wall, gets none)
    information: Literal["point", "plane"] = "point"
    # a video is placed where the largest set of its verified loops with placed videos agree it is
    placement_tolerance_m: float = 0.15  # its keyframes' centre within this of each other ...
    placement_tolerance_deg: float = 5.0  # ... and its orientation within this
    min_placement_support: int = 2  # loops that must agree; fewer: the video stays unregistered
    # ... and they must see the video from two viewpoints at least this far apart or turned this far from
    # each other: one view, however often revisited, is one piece of evidence, and a look-alike room (the
    # same wallpaper and rug) can match it (bench_robustness.py: 5 agreeing loops from keyframes within 4 cm)
    placement_baseline_m: float = 0.3
    placement_turn_deg: float = 30.0


@dataclass
class Keyframe:
    key: int  # graph key
    video: str
    index: int  # frame index in the stored video
    features: Features
    points: np.ndarray  # (N, 3) camera-frame points from depth (subsampled)
    K_rgb: np.ndarray
    K_depth: np.ndarray
    depth: np.ndarray = field(repr=False, default=None)
    dense: object = field(repr=False, default=None)  # featuremetric.DenseFeatures, when that step is on
    _icp_clouds: dict = field(repr=False, default_factory=dict)

    def icp_cloud(self, voxel: float) -> o3d.geometry.PointCloud:
        """The keyframe's points downsampled with normals, computed once for all its candidate pairs."""
        if voxel not in self._icp_clouds:
            self._icp_clouds[voxel] = icp_cloud(self.points, voxel)
        return self._icp_clouds[voxel]


@dataclass
class Verification:
    a: int  # keys
    b: int
    ok: bool
    reason: str  # why it failed ("" when ok)
    T_ab: np.ndarray | None = None  # pose of b in a
    information: np.ndarray | None = None
    stats: dict = field(default_factory=dict)


def candidates(keyframes: list[Keyframe], T_world: dict[int, np.ndarray], config: LoopConfig,
               new_keys: set[int] | None = None) -> list[tuple[int, int, str]]:
    """Pairs (a, b, how) to verify: retrieval and proximity, across videos and far apart within one.
    With ``new_keys``, only pairs with at least one new keyframe (an incremental session)."""
    G = np.stack([k.features.global_descriptor for k in keyframes])
    sim = G @ G.T
    video = np.array([k.video for k in keyframes])
    index = np.array([k.index for k in keyframes])
    new = np.array([new_keys is None or k.key in new_keys for k in keyframes])

    def allowed(i):  # partners j of keyframe i: another video, or far apart in time; one of them new
        ok = (video != video[i]) | (np.abs(index - index[i]) >= config.min_frame_gap)
        ok[i] = False
        return ok & (new | new[i])

    seen, proposers = Counter(), []
    for i, k in enumerate(keyframes):
        if seen[k.video] % config.proposer_stride == 0:
            proposers.append(i)
        seen[k.video] += 1
    pairs = {}
    for i in proposers:
        ok = allowed(i) & (sim[i] >= config.min_similarity)
        order = np.argsort(-sim[i])
        for same, top_k in ((False, config.retrieval_top_k), (True, config.retrieval_top_k_same_video)):
            for j in order[ok[order] & ((video[order] == video[i]) == same)][:top_k]:
                pairs.setdefault(tuple(sorted((i, int(j)))), "retrieval")
    placed = np.array([k.key in T_world for k in keyframes])
    if placed.any():
        poses = np.stack([T_world[k.key] if p else np.eye(4) for k, p in zip(keyframes, placed)])
        cos_max = np.cos(np.radians(config.proximity_angle_deg))
        for i in [i for i in proposers if placed[i]]:
            d = np.linalg.norm(poses[:, :3, 3] - poses[i, :3, 3], axis=1)
            cos = (np.einsum("nij,ij->n", poses[:, :3, :3], poses[i, :3, :3]) - 1) / 2  # cos of relative angle
            near = np.flatnonzero(allowed(i) & placed & (d < config.proximity_radius) & (cos > cos_max))
            for j in near[np.argsort(d[near], kind="stable")][:config.proximity_top_k]:
                pairs.setdefault(tuple(sorted((i, int(j)))), "proximity")
    return [(keyframes[i].key, keyframes[j].key, how) for (i, j), how in sorted(pairs.items())]


def lift(keypoints_rgb: np.ndarray, depth: np.ndarray, K_rgb: np.ndarray, K_depth: np.ndarray):
    """3-D points (camera frame) of RGB keypoints, reading depth at the corresponding depth pixel."""
    rays = (keypoints_rgb - K_rgb[:2, 2]) / np.diag(K_rgb)[:2]
    uv = np.round(rays * np.diag(K_depth)[:2] + K_depth[:2, 2]).astype(int)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < depth.shape[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < depth.shape[0])
    z = np.zeros(len(uv))
    z[inside] = depth[uv[inside, 1], uv[inside, 0]]
    valid = z > 0
    return np.column_stack([rays * z[:, None], z]), valid


def verify(a: Keyframe, b: Keyframe, config: LoopConfig, T_seed: np.ndarray | None = None) -> Verification:
    """XFeat matches -> PnP RANSAC -> ICP gates -> coarse-to-fine ICP. With ``T_seed`` (b's pose in a
    from the localizer's placements), a pair whose features fail to give a pose is tried once more by
    ICP from the seed, through the same gates (the correction now measured from the seed)."""
    v = _verify_features(a, b, config)
    if v.ok or T_seed is None or "icp_fitness" in v.stats:  # passed, no seed, or failed at ICP itself
        return v
    v.stats["start"] = "localizer"
    v.stats["features_failed"] = v.reason
    return _refine_icp(a, b, T_seed, v.stats, config)


def _verify_features(a: Keyframe, b: Keyframe, config: LoopConfig) -> Verification:
    ia, ib = match(a.features, b.features, config.min_cossim)
    stats = {"matches": int(len(ia))}
    if len(ia) < config.min_matches:
        return Verification(a.key, b.key, False, f"too few feature matches ({len(ia)} < {config.min_matches})",
                            stats=stats)
    X, valid = lift(a.features.keypoints[ia], a.depth, a.K_rgb, a.K_depth)
    if valid.sum() < config.min_pnp_inliers:
        return Verification(a.key, b.key, False, f"too few matches with depth ({valid.sum()} < "
                            f"{config.min_pnp_inliers})", stats=stats)
    fx, fy, cx, cy = b.K_rgb[0, 0], b.K_rgb[1, 1], b.K_rgb[0, 2], b.K_rgb[1, 2]
    camera = {"model": "PINHOLE", "width": b.features.image_size[0], "height": b.features.image_size[1],
              "params": [fx, fy, cx, cy]}
    pose, info = poselib.estimate_absolute_pose(b.features.keypoints[ib][valid].astype(np.float64), X[valid],
                                                camera, {"max_reproj_error": config.pnp_reprojection_px,
                                                         "seed": config.pnp_seed})
    stats["pnp_inliers"] = int(info["num_inliers"])
    if info["num_inliers"] < config.min_pnp_inliers:
        return Verification(a.key, b.key, False, f"too few PnP inliers ({info['num_inliers']} < "
                            f"{config.min_pnp_inliers})", stats=stats)
    T_b_a = np.eye(4)
    T_b_a[:3, :3], T_b_a[:3, 3] = pose.R, pose.t
    T_pnp = np.linalg.inv(T_b_a)  # pose of b in a
    return _refine_icp(a, b, T_pnp, stats, config)


def _refine_icp(a: Keyframe, b: Keyframe, T_init: np.ndarray, stats: dict, config: LoopConfig) -> Verification:
    target, source = a.icp_cloud(config.icp_voxel), b.icp_cloud(config.icp_voxel)
    result = point_to_plane(source, target, T_init, config.icp_max_distance, config.icp_iterations)
    T_ab = np.asarray(result.transformation)
    correction, correction_deg = pose_difference(T_init, T_ab)
    stats.update(icp_fitness=float(result.fitness), icp_rmse=float(result.inlier_rmse), icp_correction=correction,
                 icp_correction_deg=correction_deg)
    failed = _gates(a, b, stats, (
        (result.fitness < config.min_icp_fitness, f"ICP fitness too low ({result.fitness:.2f} < "
                                                  f"{config.min_icp_fitness})"),
        (result.inlier_rmse > config.max_icp_rmse, f"ICP rmse too high ({result.inlier_rmse:.3f} m > "
                                                   f"{config.max_icp_rmse})"),
        (correction > config.max_icp_correction, f"ICP moved far from {stats.get('start', 'PnP')} ({correction:.2f} m "
                                                 f"> {config.max_icp_correction})"),
        (correction_deg > config.max_icp_correction_deg, f"ICP turned far from {stats.get('start', 'PnP')} "
                                                         f"({correction_deg:.1f} > {config.max_icp_correction_deg} "
                                                         "deg)")))
    if failed:
        return failed
    # the gates passed: refine coarse to fine, and hold the refined pose to the same fitness and RMSE gates
    # (at the coarse clouds and distance) so that what enters the graph is what was checked
    voxels = config.icp_refine_voxels
    T_fine = refine_icp([a.icp_cloud(v) for v in voxels], [b.icp_cloud(v) for v in voxels], T_ab, voxels,
                        config.icp_refine_method, config.icp_iterations, config.icp_refine_tolerance)
    shift, shift_deg = pose_difference(T_ab, T_fine)
    fitness, rmse = fit_quality(source, target, T_fine, config.icp_max_distance)
    stats.update(refine_shift=shift, refine_shift_deg=shift_deg, refined_fitness=fitness, refined_rmse=rmse)
    failed = _gates(a, b, stats, (
        (fitness < config.min_icp_fitness, f"the refined pose fits too little ({fitness:.2f} < "
                                           f"{config.min_icp_fitness})"),
        (rmse > config.max_icp_rmse, f"the refined pose fits too loosely ({rmse:.3f} m > {config.max_icp_rmse})")))
    if failed:
        return failed
    T_ab = T_fine
    info, _ = icp_information(np.asarray(target.points), np.asarray(source.points), T_ab, config.icp_max_distance,
                              config.point_sigma, config.effective_points, config.information == "plane")
    return Verification(a.key, b.key, True, "", T_ab, info, stats)


def _gates(a: Keyframe, b: Keyframe, stats: dict, checks) -> Verification | None:
    """The failed verification of the first (failed, reason) check that failed; None when all passed."""
    reason = next((reason for bad, reason in checks if bad), None)
    return None if reason is None else Verification(a.key, b.key, False, reason, stats=stats)
