"""The observer: a person walking around the home holding the phone. In agent videos they wander,
stand still or walk fast towards the agent, and look at it most of the time; in the walkthrough
they walk a loop through the room scanning it. The phone shakes in the hand.

Camera pose: T_world_cam, OpenCV axes (x right, y down, z forward), world z up."""

from dataclasses import dataclass

import numpy as np

from a2s_slam.synth.home import ROOM, Grid
from a2s_slam.synth.planning import path_length, plan, point_along
from a2s_slam.synth.rigid import pose, rot_z, wrap_angle

OBSERVER_MODES = ("wander", "still", "approach", "scan")
RADIUS = 0.35  # metres: the observer's footprint for planning
EYE_HEIGHT = 1.35  # the phone's height above the floor


@dataclass
class Shake:
    """Hand shake: Ornstein-Uhlenbeck noise on the phone's rotation (rad) and position (m)."""
    rot: np.ndarray
    pos: np.ndarray

    def step(self, rng: np.random.Generator, dt: float, walking: bool):
        a = np.exp(-dt / 0.25)
        amp = 1.6 if walking else 1.0
        self.rot = a * self.rot + np.sqrt(1 - a * a) * rng.normal(0, 0.006 * amp, 3)
        self.pos = a * self.pos + np.sqrt(1 - a * a) * rng.normal(0, 0.003 * amp, 3)


def camera_pose(eye, yaw: float, pitch: float, shake: Shake) -> np.ndarray:
    """T_world_cam for a phone at ``eye`` looking along (yaw, pitch), with shake applied."""
    # camera axes in the world for yaw = pitch = 0: looking along +x, x right = -y, y down = -z
    base = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    c, s = np.cos(pitch), np.sin(pitch)
    tilt = np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])  # pitch up about the camera's x axis
    rx, ry, rz = shake.rot
    jitter = rot_z(rz) @ np.array([[1, 0, 0], [0, np.cos(rx), -np.sin(rx)], [0, np.sin(rx), np.cos(rx)]]) @ \
        np.array([[np.cos(ry), 0, np.sin(ry)], [0, 1, 0], [-np.sin(ry), 0, np.cos(ry)]])
    R = rot_z(yaw) @ base @ tilt @ jitter
    return pose(R, np.asarray(eye, float) + shake.pos)


class Observer:
    """Walks on the free cells of ``free`` (inflated for RADIUS); step() gives the phone's pose."""

    def __init__(self, grid: Grid, free: np.ndarray, rng: np.random.Generator, start_xy, dt: float = 0.1):
        self.grid, self.free, self.rng, self.dt = grid, free, rng, dt
        self.xy = np.asarray(start_xy, float).copy()
        self.vel = np.zeros(2)
        self.heading = float(rng.uniform(-np.pi, np.pi))
        self.yaw, self.pitch = self.heading, -0.3
        self.mode, self.mode_end, self.path, self.s, self.speed = 1, 0.0, None, 0.0, 0.0
        self.gaze_agent, self.gaze_end, self.gaze_target = True, 0.0, np.zeros(3)
        self.step_phase = 0.0
        self.shake = Shake(np.zeros(3), np.zeros(3))

    # ---------------------------------------------------------------- where to go

    def _choose_mode(self, t: float, agent_xy):
        r = self.rng.random()
        if r < 0.4:
            self.mode, self.mode_end, self.path = 1, t + self.rng.uniform(3.0, 8.0), None
            return
        if r < 0.6 and agent_xy is not None and np.linalg.norm(agent_xy - self.xy) > 1.6:
            self.mode, self.cruise = 2, self.rng.uniform(1.1, 1.5)
            self.path, self.s = plan(self.free, self.grid, self.xy, agent_xy), 0.0
        else:
            self.mode, self.cruise = 0, self.rng.uniform(0.5, 0.9)
            self.path, self.s = plan(self.free, self.grid, self.xy, self._wander_target(agent_xy)), 0.0
        if self.path is None:
            self.mode, self.mode_end = 1, t + 2.0
        else:
            self.mode_end = t + 20.0

    def _wander_target(self, agent_xy):
        rows, cols = np.nonzero(self.free)
        cells = self.grid.centre_of(rows, cols)
        centre = self.xy if agent_xy is None else agent_xy
        d = np.linalg.norm(cells - centre, axis=1)
        ok = cells[(d > 1.2) & (d < 3.5)] if agent_xy is not None else cells
        return ok[self.rng.integers(len(ok))] if len(ok) else self.xy

    def _walk(self, stop_short: float = 0.0):
        remaining = path_length(self.path) - self.s - stop_short
        target = min(self.cruise, np.sqrt(2 * 1.2 * max(remaining, 0.0)))
        self.speed = float(np.clip(target, self.speed - 1.5 * self.dt, self.speed + 1.2 * self.dt))
        self.s += self.speed * self.dt
        new_xy, tangent = point_along(self.path, self.s)
        self.heading = float(np.arctan2(tangent[1], tangent[0]))
        return new_xy, remaining - self.speed * self.dt <= 0.02

    # ---------------------------------------------------------------- the step

    def step(self, t: float, agent_xy=None, agent_z: float = 0.15):
        """Advance by dt in an agent video; returns T_world_cam."""
        if t >= self.mode_end:
            self._choose_mode(t, agent_xy)
        new_xy = self.xy
        if self.mode in (0, 2) and self.path is not None:
            stop = 0.0
            if self.mode == 2 and agent_xy is not None:  # stop about a metre before the agent
                stop = max(0.0, path_length(self.path) - self.s - (np.linalg.norm(agent_xy - self.xy) - 1.0))
            new_xy, arrived = self._walk(stop)
            if arrived:
                self.mode, self.mode_end, self.path = 1, t + self.rng.uniform(2.0, 6.0), None
        else:
            self.speed = 0.0
        self.vel = (new_xy - self.xy) / self.dt
        self.xy = new_xy
        if t >= self.gaze_end:  # attention: on the agent most of the time, else around the room
            self.gaze_agent = agent_xy is not None and self.rng.random() < 0.75
            self.gaze_end = t + self.rng.uniform(1.5, 4.0)
            self.gaze_target = np.array([self.rng.uniform(0.3, ROOM[0] - 0.3), self.rng.uniform(0.3, ROOM[1] - 0.3),
                                         self.rng.uniform(0.2, 1.6)])
        target = np.array([*agent_xy, agent_z]) if self.gaze_agent else self.gaze_target
        return self._camera(target, rate=2.0)

    def _camera(self, target, rate: float) -> np.ndarray:
        eye = np.array([*self.xy, EYE_HEIGHT]) + 0.15 * np.array([np.cos(self.yaw), np.sin(self.yaw), 0.0])
        self.step_phase += 2 * np.pi * self.speed * self.dt / 1.3
        eye[2] += 0.012 * np.sin(2 * self.step_phase) * min(self.speed, 1.0)
        d = target - eye
        want_yaw = np.arctan2(d[1], d[0])
        want_pitch = np.clip(np.arctan2(d[2], np.hypot(d[0], d[1])), -1.1, 0.6)
        a = 1.0 - np.exp(-self.dt / 0.35)
        step = rate * self.dt
        self.yaw = float(wrap_angle(self.yaw + np.clip(a * wrap_angle(want_yaw - self.yaw), -step, step)))
        self.pitch = float(self.pitch + np.clip(a * (want_pitch - self.pitch), -step, step))
        self.shake.step(self.rng, self.dt, self.speed > 0.1)
        return camera_pose(eye, self.yaw, self.pitch, self.shake)


def walkthrough_tour(grid: Grid, free: np.ndarray) -> np.ndarray:
    """A loop through the room's free space visiting points near all four walls and the middle."""
    ring = [(0.25, 0.2), (0.5, 0.15), (0.8, 0.2), (0.85, 0.5), (0.75, 0.75), (0.5, 0.6), (0.25, 0.8), (0.15, 0.5)]
    pts = [ROOM[:2] * np.array(f) for f in ring]
    path = [plan(free, grid, pts[0], pts[0])[-1:]]
    for a, b in zip(pts, pts[1:] + pts[:1]):
        leg = plan(free, grid, path[-1][-1], b)
        if leg is not None:
            path.append(leg[1:])
    return np.concatenate(path)


def walkthrough(grid: Grid, free: np.ndarray, rng: np.random.Generator, frames: int, dt: float = 0.1):
    """Camera poses (frames, 4, 4) and floor positions of a scan of the whole room."""
    tour = walkthrough_tour(grid, free)
    obs = Observer(grid, free, rng, tour[0], dt)
    speed = float(np.clip(path_length(tour) / (frames * dt), 0.3, 1.0))
    poses, xys = [], []
    centre = np.array([ROOM[0] / 2, ROOM[1] / 2, 0.7])
    for i in range(frames):
        t = i * dt
        obs.speed = speed
        new_xy, _ = point_along(tour, speed * t)
        obs.vel, obs.xy = (new_xy - obs.xy) / dt, new_xy
        sweep = 1.1 * np.sin(0.35 * t)  # look left and right of the room's centre, up and down
        to_c = centre - np.array([*obs.xy, EYE_HEIGHT])
        ang = np.arctan2(to_c[1], to_c[0]) + sweep
        dist = 2.5
        target = np.array([obs.xy[0] + dist * np.cos(ang), obs.xy[1] + dist * np.sin(ang),
                           EYE_HEIGHT - 0.9 + 0.7 * np.sin(0.23 * t + 1.0)])
        poses.append(obs._camera(target, rate=1.5))
        xys.append(obs.xy.copy())
    return np.stack(poses), np.stack(xys)
