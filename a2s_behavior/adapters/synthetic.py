"""The synthetic world's ground truth as motion: a generated world's ``ground_truth.npz`` files
(``read_world``), or the same simulation without rendering, for training sets of any size
(``simulate_world``). The scene grid is the day's furniture voxelised from its primitives, the room's
walls as occupied cells; the observer is the phone's camera."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np

from a2s_behavior.data import Motion, MotionError, SceneGrid
from a2s_slam.synth import agent as agent_mod
from a2s_slam.synth import generate, home
from a2s_slam.synth.presets import get_preset
from a2s_slam.synth.primitives import primitive_table

VOXEL = 0.1  # metres
HEIGHT = 1.6  # metres of the room kept in the grid (the default crop, 8 cells of 0.2 m, reads all of it)
MARGIN = 0.4  # metres of wall around the room


def voxelize(prim_kind, prim_T_world, prim_size, voxel: float = VOXEL) -> SceneGrid:
    """Occupancy of the home's primitives (boxes, cylinders, ellipsoids) at cell centres; the room
    primitive is its walls: every cell outside the room is occupied."""
    lo = np.array([-MARGIN, -MARGIN, 0.0])
    shape = np.ceil((np.array([*home.ROOM[:2] + 2 * MARGIN, HEIGHT])) / voxel).astype(int)
    axes = [lo[i] + (np.arange(shape[i]) + 0.5) * voxel for i in range(3)]
    P = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    occ = ((P[:, :2] < 0) | (P[:, :2] > home.ROOM[:2])).any(1)
    for kind, T, size in zip(prim_kind, prim_T_world, prim_size):
        if kind == "room":
            continue
        q = (P - T[:3, 3]) @ T[:3, :3]  # points in the shape's frame
        if kind == "box":
            inside = (np.abs(q) <= size + voxel / 2).all(1)
        elif kind == "cylinder":
            inside = (np.hypot(q[:, 0], q[:, 1]) <= size[0] + voxel / 2) & (np.abs(q[:, 2]) <= size[2] + voxel / 2)
        else:  # ellipsoid
            inside = ((q / (size + voxel / 2)) ** 2).sum(1) <= 1.0
        occ |= inside
    return SceneGrid(occ.reshape(shape).astype(np.uint8), lo, voxel)


def motion_from_ground_truth(gt, name: str, source: str = "") -> Motion:
    """One agent video's ground truth (a dict or an NpzFile with the keys of docs/formats.md)."""
    if not bool(gt["has_agent"]):
        raise MotionError(f"{source or name}: a video without the agent (the walkthrough) has no motion")
    T_cam = np.asarray(gt["T_world_cam"], float)
    return Motion(name=name, timestamps=np.asarray(gt["timestamps"], float),
                  T_world_agent=np.asarray(gt["T_world_agent"], float), bones=np.asarray(gt["T_world_bones"], float),
                  observers=T_cam[:, None, :3, 3].copy(), T_world_observer=T_cam,
                  scene=voxelize(gt["prim_kind"], gt["prim_T_world"], gt["prim_size"]), source=source)


def read_world(folder: str | Path) -> list[Motion]:
    """Every agent video of a world written by ``a2s-synth`` (the walkthrough has no agent)."""
    folder = Path(folder)
    try:
        world = json.loads((folder / "world.json").read_text())
    except FileNotFoundError:
        raise MotionError(f"{folder}: no world.json; is this a folder written by a2s-synth?") from None
    out = []
    for v in world["videos"]:
        if v["walkthrough"]:
            continue
        path = folder / v["name"] / world["ground_truth_file"]
        if not path.exists():
            raise MotionError(f"{path}: missing (the world's video {v['name']} was not generated completely)")
        with np.load(path) as gt:
            out.append(motion_from_ground_truth(gt, v["name"], str(path)))
    return out


def _world(videos: int, frames: int, seed: int, days: int | None, agent: str, fps: float, only=None):
    """(index, plan, scene, body) of each agent video (of those in ``only``, if given)."""
    preset = get_preset("demo", videos=videos, frames=frames, days=days or max(1, videos // 2), agent=agent, fps=fps)
    base = home.base_layout()
    body = agent_mod.make_body(agent)
    for i, v in enumerate(generate.plan_videos(preset)[1:]):
        if only is None or i in only:
            yield i, v, generate.Scene.build(home.day_layout(base, v.day, generate.rng_for(seed, 1, v.day)), body), body


def simulate_world(videos: int, frames: int, seed: int = 0, days: int | None = None, agent: str = "cat",
                   fps: float = 10.0) -> list[Motion]:
    """``videos`` agent videos of ``frames`` frames over ``days`` days (furniture moves between days),
    simulated exactly as ``a2s-synth`` does (same policy, observer and bones; same seed, same tracks
    as the rendered world's) but without rendering: ~0.5 ms per frame."""
    out = []
    for _, v, scene, body in _world(videos, frames, seed, days, agent, fps):
        track = generate.simulate(v, scene, body, fps, generate.rng_for(seed, 2, v.index))
        prims = primitive_table(scene.prims)
        gt = {"has_agent": True, "T_world_cam": track["T_world_cam"], "timestamps": np.arange(v.frames) / fps,
              "T_world_agent": track["T_world_agent"], "T_world_bones": track["T_world_bones"], **prims}
        out.append(motion_from_ground_truth(gt, v.name, f"synthetic seed {seed} {v.name}"))
    return out


def world_places(videos: int, frames: int, seed: int = 0, days: int | None = None, agent: str = "cat",
                 fps: float = 10.0) -> list[np.ndarray]:
    """(4, 2) floor positions of the places of interest (``home.PLACES``: bowl, bed, sofa, window) of each
    agent video's day, in ``simulate_world``'s order: what the policy walks to, hidden from the motion."""
    return [scene.places for _, _, scene, _ in _world(videos, frames, seed, days, agent, fps)]


def oracle_futures(starts: dict[int, list[int]], k: int, future: int, videos: int, frames: int, seed: int = 0,
                   days: int | None = None, agent: str = "cat", fps: float = 10.0,
                   rollout_seed: int | None = 0) -> dict:
    """What the simulator itself predicts: for agent video ``i`` (0-based, as ``simulate_world`` orders
    them) and each frame t of ``starts[i]``, the simulation's full state after frame t (policy and
    observer, hidden timers and plans included) rolled forward ``future`` frames ``k`` times with fresh
    randomness (``rollout_seed``; None keeps the simulation's own, which replays what happened).
    {(i, t): (k, future, 3) world x, y, yaw}: the best any predictor could do."""
    out = {}
    for i, v, scene, body in _world(videos, frames, seed, days, agent, fps, only=starts):
        wanted = set(starts[i])
        states = {}

        def keep(t, pol, obs, states=states, wanted=wanted):
            if t in wanted:
                states[t] = copy.deepcopy((pol, obs))

        generate.simulate(v, scene, body, fps, generate.rng_for(seed, 2, v.index), on_step=keep)
        for t, state in states.items():
            rolls = np.zeros((k, future, 3))
            for j in range(k):
                pol, obs = copy.deepcopy(state)
                if rollout_seed is not None:
                    pol.rng = obs.rng = np.random.default_rng([rollout_seed, i, t, j])
                for s in range(future):
                    generate.step_world((t + 1 + s) / fps, pol, obs)
                    rolls[j, s] = (*pol.state.xy, pol.state.yaw)
            out[(i, t)] = rolls
    return out
