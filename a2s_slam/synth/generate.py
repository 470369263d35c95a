"""The generator: a preset and a seed in, a folder of Record3D captures with ground truth out.

    DIR/world.json                   preset, seed, videos (the walkthrough first), bone tree
    DIR/00_walkthrough/              the room scanned without the agent (day 0)
    DIR/01_day01/ ... NN_dayDD/      agent videos, each: metadata, rgbd/, ground_truth.npz

Each video is simulated first (policy, observer, bones: cheap), then rendered frame by frame and
streamed to disk; a video is written under a temporary name and renamed when complete.
"""

import json
import os
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from a2s_slam.synth import agent as agent_mod
from a2s_slam.synth import home, observer, policy, render, sensor
from a2s_slam.synth.presets import Preset
from a2s_slam.synth.primitives import primitive_table
from a2s_slam.synth.record3d_writer import Record3DWriter
from a2s_slam.synth.rigid import pose, rot_z

GROUND_TRUTH = "ground_truth.npz"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class VideoPlan:
    name: str
    day: int
    walkthrough: bool
    frames: int
    index: int


def rng_for(seed: int, *stream: int) -> np.random.Generator:
    """Independent random stream per (seed, purpose, index): a video's randomness never depends
    on how many videos came before it."""
    return np.random.default_rng(np.random.SeedSequence([seed, *stream]))


def intrinsics(preset: Preset) -> tuple[np.ndarray, np.ndarray]:
    """K of the RGB image (a phone's field of view, principal point slightly off centre) and of depth."""
    w, h = preset.width, preset.height
    f = (w / 2) / np.tan(np.radians(preset.hfov_deg) / 2)
    K = np.array([[f, 0.0, (w - 1) / 2 + 0.006 * w], [0.0, f, (h - 1) / 2 - 0.004 * h], [0.0, 0.0, 1.0]])
    s = preset.depth_stride
    K_depth = np.diag([1.0 / s, 1.0 / s, 1.0]) @ K  # the same field, as a phone's depth map spans its image:
    K_depth[:2, 2] += 0.5 / s - 0.5  # pixel centres at integers in both, so a centre c maps to (c + 0.5) / s - 0.5
    return K, K_depth


def plan_videos(preset: Preset) -> list[VideoPlan]:
    """The walkthrough (day 0), then the agent videos spread evenly over days 1..days."""
    out = [VideoPlan("00_walkthrough", 0, True, preset.walkthrough_frames, 0)]
    for i in range(preset.videos):
        day = 1 + i * preset.days // preset.videos
        out.append(VideoPlan(f"{i + 1:02d}_day{day:02d}", day, False, preset.frames, i + 1))
    return out


def generate(preset: Preset, out: Path, seed: int = 0, progress: bool = False, only: list[str] | None = None) -> dict:
    """Generate the world of ``preset`` into ``out``; returns the world description (world.json)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    base = home.base_layout()  # 1. the home
    layouts = [home.day_layout(base, d, rng_for(seed, 1, d)) for d in range(preset.days + 1)]  # 2. its days
    body = agent_mod.make_body(preset.agent)  # 3. the agent's body
    videos = plan_videos(preset)  # 4. which videos on which day
    K_rgb, K_depth = intrinsics(preset)
    with Progress(progress, preset.total_frames) as bar:
        for v in videos:
            if only is None or v.name in only:
                write_video(v, layouts[v.day], body, preset, K_rgb, K_depth, seed, out, bar)  # 5. each video
    world = describe_world(preset, seed, videos, body, layouts)
    _write_atomic(out / "world.json", json.dumps(world, indent=1).encode())  # 6. the index
    return world


def write_video(v: VideoPlan, layout, body, preset: Preset, K_rgb, K_depth, seed: int, out: Path, bar,
                light: home.Lighting | None = None, room_seed: int = home.ROOM_SEED):
    """Simulate, render and write one video (under a temporary name, renamed when complete); its light is
    drawn from the seed unless given."""
    scene = Scene.build(layout, body, room_seed)
    track = simulate(v, scene, body, preset.fps, rng_for(seed, 2, v.index))
    light = light or home.sample_lighting(rng_for(seed, 3, v.index))
    tmp = out / f".tmp_{v.name}"
    shutil.rmtree(tmp, ignore_errors=True)
    labels = render_frames(v, track, scene, body, preset, K_rgb, K_depth, light, rng_for(seed, 4, v.index), tmp, bar)
    gt = ground_truth(v, track, labels, scene, body, preset, K_rgb, K_depth, light)
    np.savez_compressed(tmp / GROUND_TRUTH, **gt)
    shutil.rmtree(out / v.name, ignore_errors=True)
    os.replace(tmp, out / v.name)


@dataclass
class Scene:
    """A day's home: its primitives, occupancy grid, free cells for the agent and the observer, places."""
    layout: list
    prims: list
    grid: home.Grid
    free_agent: np.ndarray
    free_observer: np.ndarray
    places: np.ndarray

    @classmethod
    def build(cls, layout, body, room_seed: int = home.ROOM_SEED) -> "Scene":
        grid = home.occupancy_grid(layout)
        free_agent = home.inflate(grid, body.radius)
        return cls(layout, home.home_primitives(layout, room_seed), grid, free_agent,
                   home.inflate(grid, observer.RADIUS), home.places(layout, free_agent, grid))


def start_agent_video(scene: Scene, body, rng: np.random.Generator, dt: float):
    """The policy and the observer at the start of an agent video: the observer 1.8-3.5 m from the
    agent, facing it."""
    pol = policy.Policy(body, scene.grid, scene.free_agent, scene.places, rng, dt=dt)
    rows, cols = np.nonzero(scene.free_observer)
    cells = scene.grid.centre_of(rows, cols)
    d = np.linalg.norm(cells - pol.state.xy, axis=1)
    start = cells[rng.choice(np.nonzero((d > 1.8) & (d < 3.5))[0])] if ((d > 1.8) & (d < 3.5)).any() else cells[0]
    obs = observer.Observer(scene.grid, scene.free_observer, rng, start, dt)
    obs.yaw = float(np.arctan2(*(pol.state.xy - start)[::-1]))  # the video starts on the agent
    return pol, obs


def step_world(t: float, pol: policy.Policy, obs: observer.Observer):
    """One step: the observer moves and looks, then the agent reacts; (T_world_cam, the policy's labels)."""
    T_cam = obs.step(t, pol.state.xy)
    return T_cam, pol.step(t, obs.xy, obs.vel)


def simulate(v: VideoPlan, scene: Scene, body, fps: float, rng: np.random.Generator, on_step=None) -> dict:
    """Camera, observer and (for agent videos) the agent's root, bones and policy labels per frame.
    ``on_step(i, policy, observer)``, if given, sees the simulation's state after each frame i."""
    dt = 1.0 / fps
    if v.walkthrough:
        T_cam, obs_xy = observer.walkthrough(scene.grid, scene.free_observer, rng, v.frames, dt)
        return {"T_world_cam": T_cam, "observer_xy": obs_xy, "observer_mode": np.full(v.frames, 3, np.int8)}
    pol, obs = start_agent_video(scene, body, rng, dt)
    keys = ("T_world_cam", "observer_xy", "observer_mode", "T_world_agent", "T_world_bones",
            "mode", "goal", "goal_xy", "since_visit", "pose_weights")
    track = {k: [] for k in keys}
    for i in range(v.frames):
        T_cam, lab = step_world(i * dt, pol, obs)
        T_agent = pose(rot_z(pol.state.yaw), (*pol.state.xy, 0.0))
        p = pol.state.pose
        for k, val in zip(keys, (T_cam, obs.xy.copy(), obs.mode, T_agent, agent_mod.pose_bones(body, T_agent, p),
                                 lab.mode, lab.goal, lab.goal_xy, lab.since_visit, (p.sit, p.lie, p.eat))):
            track[k].append(val)
        if on_step is not None:
            on_step(i, pol, obs)
    return {k: np.asarray(val) for k, val in track.items()}


def render_frames(v: VideoPlan, track: dict, scene: Scene, body, preset: Preset, K_rgb, K_depth, light, rng,
                  folder: Path, bar):
    """Render every frame, add the phone's noise and stream it to disk; returns per-pixel labels (at the
    depth map's resolution: a depth smaller than the image is rendered on its own grid, ``K_depth``)."""
    s, (dw, dh) = preset.depth_stride, preset.depth_size
    writer = Record3DWriter(folder, K_rgb, (preset.width, preset.height), (dw, dh), preset.fps, preset.jpeg_quality)
    n_home = len(scene.prims)
    part_of = np.array([-1] * n_home + list(range(agent_mod.N_BONES)) + [-1], np.int8)  # index -1 -> last
    object_of = np.array([p.object_id for p in scene.prims] + [agent_mod.AGENT_ID] * agent_mod.N_BONES + [0], np.uint8)
    parts = np.zeros((v.frames, dh, dw), np.int8)
    objects = np.zeros((v.frames, dh, dw), np.uint8)
    for i in range(v.frames):
        prims = scene.prims
        if not v.walkthrough:
            prims = prims + agent_mod.body_primitives(body, track["T_world_bones"][i])
        r = render.render(prims, K_rgb, preset.width, preset.height, track["T_world_cam"][i], light)
        d = r if s == 1 else render.render(prims, K_depth, dw, dh, track["T_world_cam"][i], light)
        depth, conf = sensor.phone_depth(d.depth, d.cos_incidence, rng)
        writer.add(sensor.sensor_rgb(r.rgb, rng), depth, conf, track["T_world_cam"][i])
        parts[i], objects[i] = part_of[d.index], object_of[d.index]
        bar.advance(v.name, v.frames)
    writer.close()
    return {"part_ids": parts, "instance_ids": objects}


def ground_truth(v: VideoPlan, track: dict, labels: dict, scene: Scene, body, preset: Preset,
                 K_rgb, K_depth, light) -> dict:
    """Everything the ground-truth file holds (see docs/formats.md, "The synthetic world")."""
    n = v.frames
    gt = {
        "timestamps": np.arange(n) / preset.fps,
        "T_world_cam": track["T_world_cam"],
        "K_rgb": K_rgb, "K_depth": K_depth,
        "rgb_size": np.array([preset.width, preset.height]), "depth_size": np.array(preset.depth_size),
        "day": np.array(v.day), "has_agent": np.array(not v.walkthrough),
        "masks": labels["instance_ids"] == agent_mod.AGENT_ID,
        "instance_ids": labels["instance_ids"], "part_ids": labels["part_ids"],
        "instance_names": np.array(home.object_names(scene.layout)),
        "observer_xy": track["observer_xy"], "observer_mode": track["observer_mode"].astype(np.int8),
        "observer_mode_names": np.array(observer.OBSERVER_MODES),
        "occupancy": scene.grid.occupied, "occupancy_origin": scene.grid.origin,
        "occupancy_cell": np.array(scene.grid.cell),
        "place_names": np.array(home.PLACES), "places_xy": scene.places,
        "light": np.array([*light.sun_dir, *light.sun, *light.ambient, *light.lamp, light.exposure]),
        **primitive_table(scene.prims),
    }
    if not v.walkthrough:
        gt.update({
            "T_world_agent": track["T_world_agent"], "T_world_bones": track["T_world_bones"],
            "bone_names": np.array(body.names), "bone_parents": body.parents,
            "bone_centres": body.centres, "bone_radii": body.radii,
            "agent_kind": np.array(body.kind), "agent_radius": np.array(body.radius),
            "mode": track["mode"].astype(np.int8), "mode_names": np.array(policy.MODES),
            "goal": track["goal"].astype(np.int8), "goal_names": np.array(policy.GOALS),
            "goal_xy": track["goal_xy"], "since_visit": track["since_visit"],
            "pose_weights": track["pose_weights"], "pose_weight_names": np.array(["sit", "lie", "eat"]),
        })
    return gt


def describe_world(preset: Preset, seed: int, videos: list[VideoPlan], body, layouts) -> dict:
    return {
        "generator": "a2s_slam.synth", "format_version": FORMAT_VERSION, "capture_format": "record3d",
        "preset": preset.model_dump(), "seed": seed, "fps": preset.fps,
        "walkthrough": videos[0].name, "ground_truth_file": GROUND_TRUTH,
        "videos": [asdict(v) for v in videos],
        "agent": {"kind": body.kind, "radius": body.radius, "bone_names": body.names,
                  "bone_parents": body.parents.tolist()},
        "days": [{"day": d, "moved": [f.name for f, b in zip(L, layouts[0]) if (f.x, f.y, f.yaw) != (b.x, b.y, b.yaw)]}
                 for d, L in enumerate(layouts)],
    }


def _write_atomic(path: Path, data: bytes):
    tmp = path.with_name(f".tmp_{path.name}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


class Progress:
    """A rich progress bar per video (or nothing)."""

    def __init__(self, enabled: bool, total: int):
        self.enabled, self.tasks = enabled, {}

    def __enter__(self):
        if self.enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn
            self.bar = Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                                TimeRemainingColumn())
            self.bar.__enter__()
        return self

    def advance(self, name: str, total: int):
        if not self.enabled:
            return
        if name not in self.tasks:
            self.tasks[name] = self.bar.add_task(name, total=total)
        self.bar.advance(self.tasks[name])

    def __exit__(self, *exc):
        if self.enabled:
            self.bar.__exit__(*exc)
