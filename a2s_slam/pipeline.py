"""Registration: every ingested video in one gravity-aligned scene frame (``a2s-register``).

    odometry -> keyframe features -> loop candidates -> verification -> initial placement
    -> pose graph (GNC) -> honest per-video states -> floor and gravity -> every frame's pose

Odometry, features and verified pairs are cached in the workspace, keyed by the video's
version (its source checksum and ingest rate) and the config, so a second session only computes
what its new videos need.
"""

from __future__ import annotations

import hashlib
import io
import json
import time
from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from a2s_slam.capture.workspace import StoredVideo, Workspace
from a2s_slam.config import StrictModel, config_hash, dump
from a2s_slam.errors import A2SError
from a2s_slam.featuremetric import DenseFeatures, FeaturemetricConfig, cache_tag, dense_features, refine
from a2s_slam.features import FeatureConfig, extract, from_npz, to_npz
from a2s_slam.floor import FloorConfig, estimate_floor
from a2s_slam.geometry import pose_difference, rotation_angle
from a2s_slam.graph import Edge, GraphConfig, PoseGraph, between_keyframes
from a2s_slam.localizer import LocalizerConfig
from a2s_slam.log import log, progress
from a2s_slam.loops import Keyframe, LoopConfig, Verification, candidates, verify
from a2s_slam.odometry import Odometry, OdometryConfig, OdometryEdge, frame_points, run_odometry
from a2s_slam.pointcloud import transform
from a2s_slam.registration_store import (
    CACHE,
    VideoRegistration,
    load_registration,
    other_versions_caches,
    save_registration,
)
from a2s_slam.seeding import Seeds, cached_localizer, seed_videos

KEY_STRIDE = 1_000_000  # graph key = video number * KEY_STRIDE + frame index


class RegisterConfig(StrictModel):
    walkthrough: str | None = None  # the video that defines the scene frame (default: the last registration's
    # walkthrough, else the first ingested)
    odometry: OdometryConfig = OdometryConfig()
    features: FeatureConfig = FeatureConfig()
    loops: LoopConfig = LoopConfig()
    featuremetric: FeaturemetricConfig = FeaturemetricConfig()
    localizer: LocalizerConfig = LocalizerConfig()
    graph: GraphConfig = GraphConfig()
    floor: FloorConfig = FloorConfig()


@dataclass
class Track:
    """One video's odometry and keyframes, as the pipeline uses them."""

    name: str
    number: int
    video: StoredVideo
    odometry: Odometry
    keyframes: list[Keyframe]

    @property
    def version(self) -> str:
        return self.video.version

    def key(self, index: int) -> int:
        return self.number * KEY_STRIDE + int(index)


def register(ws: Workspace, config: RegisterConfig) -> dict:
    names = ws.videos()
    if not names:
        raise A2SError(f"{ws.path}: no ingested videos; run a2s-ingest first")
    walkthrough = config.walkthrough or previous_walkthrough(ws, names) or names[0]
    if walkthrough not in names:
        raise A2SError(f"walkthrough '{walkthrough}' is not an ingested video (videos: {', '.join(names)})")
    check_dense_backends(config)
    other_versions_caches(ws)
    timings: dict[str, float] = {}
    with ws.writing():
        ws.mark_dead_runs()
        inputs = hashlib.sha256("".join(ws.video_version(n) for n in names).encode()).hexdigest()
        run_id = ws.start_run("register", None, dump(config), config_hash(config), inputs)
        try:
            report = _register(ws, names, walkthrough, config, timings)
        except BaseException as e:
            ws.finish_run(run_id, "interrupted" if isinstance(e, KeyboardInterrupt) else "failed", str(e) or repr(e))
            raise
        ws.finish_run(run_id, "done", summary={v: s["state"] for v, s in report["videos"].items()})
    return report


def previous_walkthrough(ws: Workspace, names: list[str]) -> str | None:
    """The walkthrough of the workspace's last registration, if it is still ingested: a later session
    keeps the scene frame it defined (a re-ingest moves a video to the end of the ingest order)."""
    try:
        previous = [r.name for r in load_registration(ws).values() if r.walkthrough]
    except A2SError:  # not registered yet
        return None
    if previous and previous[0] in names:
        return previous[0]
    return None


def check_dense_backends(config: RegisterConfig) -> None:
    """A DINOv2 backend's checkpoint must exist before any step runs (it raises ConfigError, saying where)."""
    from a2s_slam.dinov2 import resolve_checkpoint
    for part in (config.featuremetric, config.localizer):
        if part.enabled and part.backend == "dinov2":
            resolve_checkpoint(part.dinov2_checkpoint)


@contextmanager
def _timed(timings: dict, step: str):
    """Add the time spent in the block to ``timings[step]``."""
    t = time.perf_counter()
    try:
        yield
    finally:
        timings[step] = timings.get(step, 0.0) + time.perf_counter() - t


@contextmanager
def _kept(save, every_s: float = 60.0):
    """Call ``save()`` at most every ``every_s`` seconds (through the ``tick`` this yields, once per
    item) and once at the end, also when the loop stops early (an error, Ctrl-C): work done is kept."""
    last = time.monotonic()

    def tick():
        nonlocal last
        if time.monotonic() - last > every_s:
            save()
            last = time.monotonic()
    try:
        yield tick
    finally:
        save()


def _register(ws: Workspace, names: list[str], walkthrough: str, config: RegisterConfig, timings: dict) -> dict:
    order = [walkthrough] + [n for n in names if n != walkthrough]
    tracks = []
    for number, name in enumerate(order):
        with _timed(timings, "odometry"):
            video = ws.video(name)
            odometry = cached_odometry(ws, video, config.odometry)  # per-video odometry
        with _timed(timings, "features"):
            keyframes = cached_keyframes(ws, video, odometry, number, config)  # keyframe features
        tracks.append(Track(name, number, video, odometry, keyframes))
    by_key = {kf.key: (t, kf) for t in tracks for kf in t.keyframes}
    seeds = Seeds()
    if config.localizer.enabled:
        with _timed(timings, "localizer"):
            seeds = seed_videos(cached_localizer(ws, tracks[0], config), tracks, config.localizer)  # f_θ seeds
    with _timed(timings, "loops"):
        seeded = seeds.placed_keyframes(tracks)
        T_world = seeded | place_walkthrough(tracks[0])
        pairs = candidates([kf for t in tracks for kf in t.keyframes], T_world, config.loops)  # retrieval+proximity
        checks = verify_pairs(ws, pairs, by_key, config, T_world, set(seeded))  # ICP edges
        dense = featuremetric_edges(ws, checks, by_key, config)  # dense feature alignment of verified pairs
    with _timed(timings, "graph"):
        placement = initial_placement(tracks, checks, config.loops)  # where each video's loops agree it is
        graph, edge_ids, dense_ids = build_graph(tracks, checks, placement, dense, config.graph)
        prior_ids = add_localizer_priors(graph, tracks, seeds, placement)
        result = graph.optimize()  # LM with robust loops, then GNC (TLS); odometry known inliers
    states = video_states(tracks, checks, placement, result, edge_ids, seeds)  # honest failure
    with _timed(timings, "floor"):
        floor = align_floor(tracks[0], result.poses, config.floor)  # gravity up, floor at z = 0
    registrations = frame_poses(tracks, result.poses, states, floor.T_scene_world)  # every frame, between its keyframes
    report = make_report(tracks, pairs, checks, placement, result, edge_ids, dense_ids, states, floor, timings)
    report["localizer"] = localizer_report(tracks, seeds, result, prior_ids, config.localizer)
    save_registration(ws, registrations, graph_in_scene_frame(graph, result, floor.T_scene_world),
                      {k: (by_key[k][0].name, by_key[k][1].index) for k in graph.initial}, report)
    return report


def graph_in_scene_frame(graph: PoseGraph, result, T_scene_world: np.ndarray) -> str:
    """g2o text of the solved graph in the scene frame; loops the graph rejected keep a '-rejected' kind."""
    graph.initial = {k: T_scene_world @ T for k, T in result.poses.items()}
    for p in graph.priors.values():
        p.T_world = T_scene_world @ p.T_world
    for i in result.rejected:
        if i in graph.edges:
            graph.edges[i].kind += "-rejected"
    return graph.to_g2o()


# ---- per-video steps ------------------------------------------------------------------------------
def _cache_name(kind: str, video: StoredVideo, config: StrictModel) -> str:
    return f"{CACHE}/{kind}-{video.name}-{video.version[:12]}-{config_hash(config)}.npz"


def _save_npz(ws: Workspace, rel: str, **arrays) -> None:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    ws.write_file(rel, buf.getvalue())


def _npz(path) -> dict:
    with np.load(path) as d:
        return dict(d)


def _json(path):
    return json.loads(path.read_text())


def cached_odometry(ws: Workspace, video: StoredVideo, config: OdometryConfig) -> Odometry:
    rel = _cache_name("odometry", video, config)
    if (d := ws.read_cache(rel, _npz)) is not None:
        edges = [OdometryEdge(int(i), int(j), T, info, float(f))
                 for i, j, T, info, f in zip(d["ei"], d["ej"], d["eT"], d["einfo"], d["efit"])]
        return Odometry(d["T"], d["keyframes"], edges, str(d["source"]), float(d["seconds"]))
    odo = run_odometry(video, config)
    _save_npz(ws, rel, T=odo.T_odom_cam, keyframes=odo.keyframes, source=odo.source, seconds=odo.seconds,
              ei=np.array([e.i for e in odo.edges], int), ej=np.array([e.j for e in odo.edges], int),
              eT=np.array([e.T_ij for e in odo.edges]).reshape(-1, 4, 4),
              einfo=np.array([e.information for e in odo.edges]).reshape(-1, 6, 6),
              efit=np.array([e.fitness for e in odo.edges]))
    return odo


def cached_keyframes(ws, video, odometry: Odometry, number: int, config: RegisterConfig) -> list[Keyframe]:
    rel = _cache_name("features", video, config.features)
    cached = ws.read_cache(rel, _npz, {})
    with_dense = config.featuremetric.enabled
    dense_rel = f"{CACHE}/dense-{video.name}-{video.version[:12]}-{cache_tag(config.featuremetric)}.npz" \
        if with_dense else None
    maps = ws.read_cache(dense_rel, _npz, {}) if with_dense else {}
    out, new, maps_added = [], {}, False

    def save():
        if new:
            _save_npz(ws, rel, **cached, **new)
        if maps_added:
            _save_npz(ws, dense_rel, **maps)
    with progress() as bar, _kept(save) as tick:
        task = bar.add_task(f"features {video.name}", total=len(odometry.keyframes))
        for index in odometry.keyframes.tolist():
            tick()
            frame = video.read(index)
            prefix = f"{index}/"
            if prefix + "keypoints" in cached:
                feats = from_npz({k[len(prefix):]: v for k, v in cached.items() if k.startswith(prefix)})
            else:
                feats = extract(frame.rgb, config.features)
                new.update({prefix + k: v for k, v in to_npz(feats).items()})
            points = frame_points(frame.depth, frame.K_depth, config.odometry)
            dense = None
            if with_dense:  # stored as float16 (half the disk); used as stored, so a rerun is identical
                if str(index) not in maps:
                    maps[str(index)], maps_added = dense_features(frame.rgb, config.featuremetric).stored(), True
                dense = DenseFeatures.from_stored(maps[str(index)], frame.rgb.shape[1::-1])
            out.append(Keyframe(number * KEY_STRIDE + index, video.name, index, feats, points, frame.K_rgb,
                                frame.K_depth, frame.depth, dense))
            bar.advance(task)
    return out


# ---- loops ----------------------------------------------------------------------------------------
def place_walkthrough(walk: Track) -> dict[int, np.ndarray]:
    return {kf.key: walk.odometry.T_odom_cam[kf.index] for kf in walk.keyframes}


def verification_hash(config: RegisterConfig) -> str:
    """Hash of the settings a verdict depends on: the loop settings but those that choose pairs or
    place videos (so a new setting counts unless it is listed here), and how the ICP clouds are cut
    from depth (``frame_points``). The features have their own hash in the cache's name."""
    choosing = {"proposer_stride", "retrieval_top_k", "retrieval_top_k_same_video", "min_similarity",
                "proximity_radius", "proximity_angle_deg", "proximity_top_k", "min_frame_gap",
                "placement_tolerance_m", "placement_tolerance_deg", "min_placement_support", "placement_baseline_m",
                "placement_turn_deg"}
    keys = {"loops": config.loops.model_dump(exclude=choosing),
            "clouds": config.odometry.model_dump(include={"target_points", "min_range", "max_range"})}
    return hashlib.sha256(json.dumps(keys, sort_keys=True).encode()).hexdigest()[:16]


def _pair_tag(by_key, a: int, b: int) -> str:
    """A pair's name in the caches: each keyframe as its video's version and frame index."""
    (ta, ka), (tb, kb) = by_key[a], by_key[b]
    return f"{ta.version[:12]}:{ka.index}|{tb.version[:12]}:{kb.index}"


def verify_pairs(ws: Workspace, pairs, by_key, config: RegisterConfig, T_world: dict | None = None,
                 seeded: set[int] = frozenset()) -> list[Verification]:
    """Verify each candidate pair, reusing earlier sessions' verdicts for the same frames and config. A
    pair with a keyframe the localizer placed (``seeded``) gets the relative pose of ``T_world`` as the
    ICP start for when its features fail (its verdict is cached under that start)."""
    rel = f"{CACHE}/verified-{verification_hash(config)}-{config_hash(config.features)}.json"
    cache = ws.read_cache(rel, _json, {})
    out = []
    # an interrupted session keeps the verdicts it reached
    with progress() as bar, _kept(lambda: ws.write_file(rel, json.dumps(cache).encode())) as tick:
        task = bar.add_task("verifying loop candidates", total=len(pairs))
        for a, b, how in pairs:
            tick()
            ka, kb = by_key[a][1], by_key[b][1]
            tag, T_seed = _pair_tag(by_key, a, b), None
            if (a in seeded or b in seeded) and a in T_world and b in T_world:
                T_seed = np.linalg.inv(T_world[a]) @ T_world[b]
                tag += "|seed:" + hashlib.sha256(np.round(T_seed, 3).tobytes()).hexdigest()[:12]
            if tag in cache:
                c = cache[tag]
                v = Verification(a, b, c["ok"], c["reason"], None if c["T"] is None else np.array(c["T"]),
                                 None if c["info"] is None else np.array(c["info"]), c["stats"])
            else:
                v = verify(ka, kb, config.loops, T_seed)
                cache[tag] = {"ok": v.ok, "reason": v.reason, "stats": v.stats,
                              "T": None if v.T_ab is None else v.T_ab.tolist(),
                              "info": None if v.information is None else v.information.tolist()}
            v.stats["candidate"] = how
            out.append(v)
            bar.advance(task)
    return out


def featuremetric_edges(ws: Workspace, checks: list[Verification], by_key,
                        config: RegisterConfig) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Check index -> (T_ab, information) of the featuremetric refinement of each verified pair, from
    its ICP pose (cached like the verdicts); empty when the step is off. Pairs that do not converge,
    or whose frames lack depth or overlap, get no edge."""
    fm = config.featuremetric
    if not fm.enabled:
        return {}
    rel = (f"{CACHE}/featuremetric-{fm.refinement_hash()}-{verification_hash(config)}-"
           f"{config_hash(config.features)}.json")
    cache = ws.read_cache(rel, _json, {})
    out = {}
    with progress() as bar, _kept(lambda: ws.write_file(rel, json.dumps(cache).encode())) as tick:
        task = bar.add_task("featuremetric refinement", total=sum(c.ok for c in checks))
        for n, c in enumerate(checks):
            if not c.ok:
                continue
            tick()
            ka, kb = by_key[c.a][1], by_key[c.b][1]
            # under the pose it starts from: a seeded pair's ICP pose changes with its seed
            start = hashlib.sha256(np.round(c.T_ab, 4).tobytes()).hexdigest()[:12]
            tag = f"{_pair_tag(by_key, c.a, c.b)}|start:{start}"
            if tag not in cache:
                r = refine(ka.dense, kb.dense, ka.depth, ka.K_rgb, kb.K_rgb, c.T_ab, fm, ka.K_depth)
                cache[tag] = {"ok": r.converged and r.inliers >= 10, "T": r.T_ij.tolist(),
                              "info": r.information.tolist(), "inliers": r.inliers, "iterations": r.iterations}
            if cache[tag]["ok"]:
                out[n] = (np.array(cache[tag]["T"]), np.array(cache[tag]["info"]))
            bar.advance(task)
    return out


@dataclass
class Placement:
    T_world: dict[int, np.ndarray]  # keyframe key -> initial pose, for every placed video
    inconsistent: set[int]  # indices of verified checks that disagree with their video's placement
    notes: dict[str, str]  # video -> why it could not be placed (its loops disagree)


def initial_placement(tracks: list[Track], checks: list[Verification], config: LoopConfig) -> Placement:
    """Walkthrough keyframes at their odometry poses; every other video moved rigidly with its odometry to
    where the largest set of its verified loops with already placed videos agree it is (each loop is one
    hypothesis of the video's placement; a consistency check in the spirit of PCM). Videos are placed
    breadth first; a video whose loops do not agree (fewer than ``min_placement_support`` in the largest
    agreeing set) stays unplaced, and the loops that disagree with a placement stay out of the graph."""
    track_of = {kf.key: t for t in tracks for kf in t.keyframes}
    T_world = place_walkthrough(tracks[0])
    placed, inconsistent, notes = {tracks[0].name}, set(), {}
    links = [i for i, c in enumerate(checks) if c.ok and track_of[c.a].name != track_of[c.b].name]
    progress_made = True
    while progress_made:
        progress_made = False
        for t in tracks[1:]:
            if t.name in placed:
                continue
            hyps = []  # (check index, T_world_odom of video t, the loop's keyframe of t)
            for i in links:
                c = checks[i]
                for src, dst, T_src_dst in ((c.a, c.b, c.T_ab), (c.b, c.a, np.linalg.inv(c.T_ab))):
                    if track_of[dst] is t and track_of[src].name in placed:
                        j = dst % KEY_STRIDE
                        hyps.append((i, T_world[src] @ T_src_dst @ np.linalg.inv(t.odometry.T_odom_cam[j]), j))
            if not hyps:
                if any(t in (track_of[checks[i].a], track_of[checks[i].b]) for i in links):
                    notes[t.name] = "its verified loops are only with videos that could not be placed"
                continue
            agree = _agreeing(t, [H for _, H, _ in hyps], config)
            if len(hyps) < config.min_placement_support:
                notes[t.name] = (f"only {len(hyps)} verified loop(s) with placed videos; "
                                 f"{config.min_placement_support} that agree are needed")
                continue
            if len(agree) < config.min_placement_support:
                notes[t.name] = (f"its {len(hyps)} verified loops with placed videos disagree on where it is "
                                 f"(at most {len(agree)} agree; {config.min_placement_support} needed)")
                continue
            views = [t.odometry.T_odom_cam[i] for i in sorted({hyps[k][2] for k in agree})]
            # one view is one piece of evidence (where a single loop may place a video, one view is enough)
            spread = _one_viewpoint(views, config) if config.min_placement_support > 1 else None
            if spread is not None:
                moved, turned = spread
                notes[t.name] = (f"its {len(agree)} agreeing loops all see it from one viewpoint (within {moved:.2f} m "
                                 f"and {turned:.0f} deg; {config.placement_baseline_m:g} m or "
                                 f"{config.placement_turn_deg:g} deg needed): one view can match a look-alike room")
                continue
            T_world_odom = hyps[agree[0]][1]
            for kf in t.keyframes:
                T_world[kf.key] = T_world_odom @ t.odometry.T_odom_cam[kf.index]
            inconsistent |= {i for k, (i, _, _) in enumerate(hyps) if k not in agree}
            notes.pop(t.name, None)
            placed.add(t.name)
            progress_made = True
    return Placement(T_world, inconsistent, notes)


def _one_viewpoint(views: list[np.ndarray], config: LoopConfig) -> tuple[float, float] | None:
    """How far apart (m) and how far turned from each other (deg) the poses (a video's own, T_odom_cam) are
    at most, when that is within both viewpoint bounds: one view revisited. None at the first pair past
    either bound: independent views."""
    def within(m: float, d: float) -> bool:
        return m < config.placement_baseline_m and d < config.placement_turn_deg

    moved = turned = 0.0
    for k, Ta in enumerate(views):
        for Tb in views[k + 1:]:
            m, d = pose_difference(Ta, Tb)
            moved, turned = max(moved, m), max(turned, d)
            if not within(moved, turned):
                return None
    return (moved, turned) if within(moved, turned) else None


def _agreeing(t: Track, hyps: list[np.ndarray], config: LoopConfig) -> list[int]:
    """Indices of the largest set of placement hypotheses that agree with one of them (itself first):
    the video's keyframes, centred, land within the tolerances of each other."""
    centre = np.append(t.odometry.T_odom_cam[t.odometry.keyframes, :3, 3].mean(0), 1.0)
    best: list[int] = []
    for i, Hi in enumerate(hyps):
        near = [j for j, Hj in enumerate(hyps)
                if np.linalg.norm((Hi @ centre - Hj @ centre)[:3]) < config.placement_tolerance_m
                and np.degrees(rotation_angle(Hi[:3, :3].T @ Hj[:3, :3])) < config.placement_tolerance_deg]
        if len(near) > len(best):
            best = [i] + [j for j in near if j != i]
    return best


def build_graph(tracks: list[Track], checks: list[Verification], placement: Placement, dense: dict,
                config: GraphConfig) -> tuple[PoseGraph, dict[int, Verification], dict[int, Verification]]:
    """Placed keyframes as poses; odometry edges (known inliers); verified loops that agree with the
    placement (robust), each with its featuremetric edge when there is one (robust); the anchor.
    Returns the graph and the ids of its ICP and its featuremetric loop edges."""
    T_world = placement.T_world
    graph = PoseGraph(config)
    for t in tracks:
        for kf in t.keyframes:
            if kf.key in T_world:
                graph.add_pose(kf.key, T_world[kf.key])
        for e in t.odometry.edges:
            if t.key(e.i) in T_world:
                graph.add_edge(Edge(t.key(e.i), t.key(e.j), e.T_ij, e.information, f"odometry-{t.odometry.source}",
                                    robust=False))
    edge_ids, dense_ids = {}, {}
    for i, c in enumerate(checks):
        if c.ok and c.a in T_world and c.b in T_world and i not in placement.inconsistent:
            edge_ids[graph.add_edge(Edge(c.a, c.b, c.T_ab, c.information, "loop-icp", robust=True))] = c
            if i in dense:
                dense_ids[graph.add_edge(Edge(c.a, c.b, *dense[i], "loop-featuremetric", robust=True))] = c
    graph.anchor(tracks[0].keyframes[0].key)
    return graph, edge_ids, dense_ids


def add_localizer_priors(graph: PoseGraph, tracks: list[Track], seeds: Seeds, placement: Placement) -> dict[int, int]:
    """A robust PriorFactorPose3 (kind 'localizer') on every seeded keyframe of the videos in the graph,
    but the walkthrough's (which the localizer learnt from). Returns prior id -> keyframe key."""
    return {graph.add_prior(kf.key, seeds.prediction[kf.key][0], seeds.prediction[kf.key][1], robust=True,
                            kind="localizer"): kf.key
            for t in tracks[1:] for kf in t.keyframes if kf.key in seeds.prediction and kf.key in placement.T_world}


def localizer_report(tracks, seeds: Seeds, result, prior_ids: dict[int, int], config: LocalizerConfig) -> dict:
    """Per video: keyframes seeded, the seeded placement's support, and how far the seeds (and the seeded
    placement) lie from the solution; priors accepted by the graph."""
    if not config.enabled:
        return {"enabled": False}
    accepted = {k for i, k in prior_ids.items() if result.inlier.get(i, False)}
    videos = {}
    for t in tracks[1:]:
        keys = [kf.key for kf in t.keyframes if kf.key in seeds.prediction]
        row = {"keyframes": len(t.keyframes), "seeded": len(keys), "fitted_to_depth": len(seeds.depth_fit & set(keys)),
               "placed": t.name in seeds.placement,
               "support": seeds.support.get(t.name, (0, 0))[0], "priors_accepted": sum(k in accepted for k in keys),
               "median_sigma_m": float(np.median([seeds.prediction[k][3] for k in keys])) if keys else None,
               "median_sigma_deg": float(np.degrees(np.median([seeds.prediction[k][2] for k in keys])))
                                   if keys else None}
        solved = [k for k in keys if k in result.poses]
        if solved:  # the localizer against the solution it seeded
            errors = np.array([pose_difference(result.poses[k], seeds.prediction[k][0]) for k in solved])
            row["median_seed_error_m"], row["median_seed_error_deg"] = map(float, np.median(errors, axis=0))
        videos[t.name] = row
    return {"enabled": True, "model": config.model, "priors": len(prior_ids), "priors_accepted": len(accepted),
            "videos": videos}


def video_states(tracks, checks, placement: Placement, result, edge_ids, seeds: Seeds) -> dict[str, dict]:
    """registered / unregistered with the reason, from what connects each video to the walkthrough."""
    anchor = tracks[0].keyframes[0].key
    main = next(c for c in result.components if anchor in c)
    track_of = {kf.key: t.name for t in tracks for kf in t.keyframes}
    states = {}
    for t in tracks:
        mine = [c for c in checks if t.name in (track_of[c.a], track_of[c.b]) and track_of[c.a] != track_of[c.b]]
        accepted = [i for i, c in edge_ids.items() if c in mine and result.inlier.get(i, False)]
        by_graph = [i for i, c in edge_ids.items() if c in mine and not result.inlier.get(i, True)]
        by_placement = [i for i in placement.inconsistent if checks[i] in mine]
        rejected = by_graph + by_placement
        ok = sum(c.ok for c in mine)
        state = {"state": "registered", "reason": "", "candidates": len(mine), "verified": ok,
                 "accepted_loops": len(accepted), "rejected_loops": len(rejected),
                 "confidence": 1.0 if t is tracks[0] else (len(accepted) / ok if ok else 0.0)}
        if t is not tracks[0] and t.keyframes[0].key not in main:
            state["state"] = "unregistered"
            if not mine:
                state["reason"] = "no loop candidates with any other video"
            elif ok == 0:
                common = Counter(c.reason.split(" (")[0] for c in mine).most_common(1)[0][0]
                state["reason"] = f"verification failed for all {len(mine)} candidates (mostly: {common})"
            elif t.name in placement.notes:
                state["reason"] = placement.notes[t.name]
            else:
                parts = [f"{len(by_graph)} rejected as outliers by the pose graph"] if by_graph else []
                parts += [f"{len(by_placement)} disagreeing with a video's placement"] if by_placement else []
                state["reason"] = f"of its {ok} verified loops, {' and '.join(parts)}" if parts else ""
                if accepted:  # in the graph, but in a piece that does not reach the walkthrough
                    others = sorted({name for i in accepted for name in (track_of[edge_ids[i].a],
                                                                         track_of[edge_ids[i].b]) if name != t.name})
                    state["reason"] += (", and " if rejected else "") + (
                        f"its {len(accepted)} accepted loops join it only to videos not connected to the "
                        f"walkthrough ({', '.join(others)})")
                state["reason"] = state["reason"] or f"its {ok} verified loops do not connect it to the walkthrough"
            state["confidence"] = 0.0
            if t.name in seeds.placement:
                agree, seeded = seeds.support[t.name]
                state["reason"] += (f"; the localizer placed it ({agree} of {seeded} seeded keyframes agree), "
                                    "which alone does not register a video")
        states[t.name] = state
    return states


def align_floor(walk: Track, poses: dict[int, np.ndarray], config: FloorConfig):
    points = np.concatenate([transform(poses[kf.key], kf.points[::4]) for kf in walk.keyframes])
    cams = np.stack([poses[kf.key] for kf in walk.keyframes])
    floor = estimate_floor(points, cams, config)
    log.info(f"scene frame: {floor.note}")
    return floor


def frame_poses(tracks, poses, states, T_scene_world) -> list[VideoRegistration]:
    """Every stored frame placed between its keyframes (``between_keyframes``); unregistered videos get NaN."""
    out = []
    for t in tracks:
        n = len(t.video)
        st = states[t.name]
        T = np.full((n, 4, 4), np.nan)
        if st["state"] == "registered":
            kf_idx = t.odometry.keyframes
            T = between_keyframes(t.odometry.T_odom_cam, kf_idx, np.array([T_scene_world @ poses[t.key(i)]
                                                                           for i in kf_idx]))
        out.append(VideoRegistration(t.name, st["state"], st["reason"], T, t.odometry.keyframes, st["confidence"],
                                     t.version, walkthrough=t.number == 0))
    return out


def make_report(tracks, pairs, checks, placement, result, edge_ids, dense_ids, states, floor, timings) -> dict:
    track_of = {kf.key: t.name for t in tracks for kf in t.keyframes}
    def loop(c, accepted, rejected_by, weight=None, residual_deg=None, residual_m=None):
        return {"a": [track_of[c.a], c.a % KEY_STRIDE], "b": [track_of[c.b], c.b % KEY_STRIDE],
                "accepted": accepted, "rejected_by": rejected_by, "weight": weight, "residual_deg": residual_deg,
                "residual_m": residual_m, **c.stats}

    loops = []
    for i, c in edge_ids.items():
        rot, trans = result.residuals[i]
        accepted = bool(result.inlier.get(i, False))
        loops.append(loop(c, accepted, None if accepted else "graph", result.weights.get(i), float(np.degrees(rot)),
                          trans))
    for i in sorted(placement.inconsistent):  # verified, but against where the other loops put the video
        loops.append(loop(checks[i], False, "placement"))
    failed = Counter(c.reason.split(" (")[0] for c in checks if not c.ok)
    n_frames = sum(len(t.video) for t in tracks)
    return {
        "videos": states,
        "edges": {"odometry": sum(len(t.odometry.edges) for t in tracks), "candidates": len(pairs),
                  "verified": sum(c.ok for c in checks), "accepted_loops": sum(lp["accepted"] for lp in loops),
                  "rejected_loops": sum(not lp["accepted"] for lp in loops),
                  "inconsistent_loops": len(placement.inconsistent), "verification_failures": dict(failed),
                  "featuremetric": len(dense_ids),
                  "accepted_featuremetric": sum(bool(result.inlier.get(i, False)) for i in dense_ids)},
        "loops": loops,
        "featuremetric_edges": [{"a": [track_of[c.a], c.a % KEY_STRIDE], "b": [track_of[c.b], c.b % KEY_STRIDE],
                                 "accepted": bool(result.inlier.get(i, False)), "weight": result.weights.get(i),
                                 "residual_deg": float(np.degrees(result.residuals[i][0])),
                                 "residual_m": result.residuals[i][1]} for i, c in dense_ids.items()],
        "components": [sorted({track_of[k] for k in comp}) for comp in result.components],
        "graph": {"poses": len(result.poses), "cost_initial": result.cost_initial, "cost_final": result.cost_final,
                  "iterations": result.iterations, "seconds": result.seconds},
        "odometry": {t.name: {"source": t.odometry.source, "keyframes": len(t.keyframes), "frames": len(t.video)}
                     for t in tracks},
        "floor": {"found": floor.found, "note": floor.note, "inlier_fraction": floor.inlier_fraction},
        "timings_s": timings, "frames": n_frames,
        "frames_per_second": n_frames / max(sum(timings.values()), 1e-9),
    }
