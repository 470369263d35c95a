"""Seeding videos with the neural localizer (a2s-register, ``localizer.enabled``).

    localizer = cached_localizer(ws, walkthrough, config)  # trained on the walkthrough once, cached
    seeds = seed_videos(localizer, tracks, config)         # a pose + information per keyframe
    seeds.placement[video]                                 # T_world_odom of each video it could place

A video's seeded placement is the hypothesis T_world_odom = T_seed[k] T_odom[k]^-1 of one of its
most certain keyframes that the most other keyframes agree with (their seeds within the tolerances
of where the hypothesis puts them). The pipeline uses it to propose loop candidates by proximity and
adds every seeded keyframe of a placed video as a robust prior; a video that the localizer places
but no verified loop connects stays unregistered.
"""

from __future__ import annotations

import numpy as np

from a2s_slam.config import config_hash
from a2s_slam.floor import FloorConfig, estimate_floor
from a2s_slam.geometry import pose_difference
from a2s_slam.localizer import Localizer, LocalizerConfig, Prediction, evenly_spaced, train_localizer
from a2s_slam.log import log, progress
from a2s_slam.pointcloud import transform
from a2s_slam.registration_store import CACHE


def walkthrough_frames(walk, config: LocalizerConfig) -> list[tuple]:
    """(rgb, T_world_cam, depth, K_rgb, K_depth) of up to ``max_frames`` walkthrough frames, evenly
    spaced, at their odometry poses (the walkthrough's odometry frame is the graph's world frame)."""
    n = len(walk.video)
    out = []
    with progress() as bar:
        idx = evenly_spaced(n, config.max_frames)
        task = bar.add_task(f"reading {walk.name} for the localizer", total=len(idx))
        for i in idx:
            f = walk.video.read(int(i))
            out.append((f.rgb, walk.odometry.T_odom_cam[i], f.depth, f.K_rgb, f.K_depth))
            bar.advance(task)
    return out


def up_direction(walk, floor: FloorConfig) -> np.ndarray:
    """The walkthrough's up (against gravity) in its odometry frame: the floor's normal (found with the
    register config's ``floor`` settings), or the cameras' mean up direction when no floor is found."""
    points = np.concatenate([transform(walk.odometry.T_odom_cam[kf.index], kf.points[::4]) for kf in walk.keyframes])
    return estimate_floor(points, walk.odometry.T_odom_cam[walk.odometry.keyframes], floor).T_scene_world[2, :3]


def cached_localizer(ws, walk, config) -> Localizer:
    """The localizer of the walkthrough ``walk`` (a pipeline Track), trained or read from the cache
    (keyed by the walkthrough's version and the localizer and odometry configs, and the floor config
    where it is not the default, since the floor orients the sampled cameras; ``use_depth`` and the
    prior floors are not part of the key: see ``LocalizerConfig.training_hash``)."""
    floor = "" if config.floor == FloorConfig() else f"-floor{config_hash(config.floor)}"
    rel = (f"{CACHE}/localizer-{walk.name}-{walk.version[:12]}-{config.localizer.training_hash()}-"
           f"{config_hash(config.odometry)}{floor}.pt")
    if (loc := ws.read_cache(rel, lambda path: Localizer.from_bytes(path.read_bytes()))) is not None:
        loc.config = config.localizer
        return loc
    loc = train_localizer(walkthrough_frames(walk, config.localizer), up_direction(walk, config.floor),
                          config.localizer)
    ws.write_file(rel, loc.to_bytes())
    return loc


class Seeds:
    def __init__(self):
        self.prediction: dict[int, tuple] = {}  # keyframe key -> (T_world_cam, information, σ_rot, σ_trans)
        self.placement: dict[str, np.ndarray] = {}  # video -> T_world_odom
        self.support: dict[str, tuple[int, int]] = {}  # video -> (keyframes agreeing, keyframes seeded)
        self.depth_fit: set[int] = set()  # keyframe keys whose seed was fitted to their depth

    def placed_keyframes(self, tracks) -> dict[int, np.ndarray]:
        """Keyframe key -> seeded pose (the placement moved by the video's odometry)."""
        return {kf.key: self.placement[t.name] @ t.odometry.T_odom_cam[kf.index]
                for t in tracks if t.name in self.placement for kf in t.keyframes}


def seed_videos(loc: Localizer, tracks, config: LocalizerConfig, tolerance_m: float = 0.3,
                tolerance_deg: float = 10.0, candidates: int = 5, min_support: int = 3) -> Seeds:
    """Localizer poses for the keyframes of every video but the walkthrough, and each video's placement."""
    seeds = Seeds()
    with progress() as bar:
        task = bar.add_task("localizing keyframes", total=sum(len(t.keyframes) for t in tracks[1:]))
        for t in tracks[1:]:
            frames = [t.video.read(kf.index) for kf in t.keyframes]
            pred: Prediction = loc.predict([f.rgb for f in frames], [f.K_rgb for f in frames],
                                           [f.depth for f in frames], [f.K_depth for f in frames])
            found = [k for k in range(len(frames)) if np.isfinite(pred.T_world_cam[k]).all()]
            for k in found:
                seeds.prediction[t.keyframes[k].key] = (pred.T_world_cam[k], pred.information[k],
                                                        float(pred.sigma_rot[k]), float(pred.sigma_trans[k]))
                if pred.depth_fit[k]:
                    seeds.depth_fit.add(t.keyframes[k].key)
            bar.advance(task, len(frames))
            odo = [t.odometry.T_odom_cam[t.keyframes[k].index] for k in found]
            hyps = [pred.T_world_cam[k] @ np.linalg.inv(odo[n]) for n, k in enumerate(found)]
            best, support = None, 0
            for n in np.argsort([pred.sigma_trans[k] for k in found])[:candidates]:  # the most certain frames
                agree = 0
                for T_o, k in zip(odo, found):
                    # where the hypothesis puts k, against k's own seed
                    metres, degrees = pose_difference(hyps[n] @ T_o, pred.T_world_cam[k])
                    agree += bool(metres < tolerance_m and degrees < tolerance_deg)
                if agree > support:
                    best, support = hyps[n], agree
            seeds.support[t.name] = (int(support), len(found))
            if best is not None and support >= min_support:
                seeds.placement[t.name] = best
            log.info("localizer: %s %s (%d of %d seeded keyframes agree)", t.name,
                     "placed" if t.name in seeds.placement else "not placed", support, len(found))
    return seeds
