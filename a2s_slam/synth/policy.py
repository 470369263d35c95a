"""The agent's behaviour policy: which place to go to next, how to get there, and how it reacts
to the observer. It depends on the past (the time since each place was last visited), on the
observer (a still, nearby observer draws the agent in; one walking fast towards it makes it flee)
and on the scene (places of interest, paths planned around the furniture); it is stochastic and
multi-modal (several goals, detours). Its internal state is saved as labels."""

from dataclasses import dataclass, field

import numpy as np

from a2s_slam.synth.agent import Body, PoseState
from a2s_slam.synth.home import PLACES, Grid
from a2s_slam.synth.planning import path_length, plan, point_along
from a2s_slam.synth.rigid import wrap_angle

GOALS = PLACES + ("observer", "away")
MODES = ("dwell", "walk", "approach", "flee")
OBSERVER, AWAY = GOALS.index("observer"), GOALS.index("away")


@dataclass(frozen=True)
class PolicyConfig:
    weight: tuple = (1.0, 0.7, 0.8, 0.9)  # base preference per place (PLACES order)
    tau: tuple = (90.0, 150.0, 45.0, 30.0)  # seconds for a place's appeal to recover after a visit
    dwell: tuple = ((3, 7), (12, 30), (6, 15), (4, 10))  # seconds spent at each place (uniform range)
    detour: float = 0.35  # probability of going through a random via point
    approach_rate: float = 0.8  # 1/s, for a still observer at distance 0 (falls linearly to 0 at range)
    approach_range: float = 2.5  # metres
    social_tau: float = 20.0  # seconds for the wish to approach to recover after greeting
    still_speed: float = 0.15  # m/s: an observer slower than this is still
    flee_speed: float = 0.5  # m/s towards the agent: faster than this is a threat
    flee_range: float = 3.0  # metres
    flee_rate: float = 5.0  # 1/s
    greet_distance: float = 0.7  # metres: an approach stops this far from the observer


@dataclass
class Labels:
    mode: int
    goal: int
    goal_xy: np.ndarray
    since_visit: np.ndarray  # (6,) seconds since each goal was last reached


@dataclass
class AgentState:
    xy: np.ndarray
    yaw: float
    mode: int = 0
    goal: int = 0
    goal_xy: np.ndarray = field(default_factory=lambda: np.zeros(2))
    path: np.ndarray | None = None
    s: float = 0.0
    speed: float = 0.0
    cruise: float = 0.0
    dwell_end: float = 0.0
    dwell_pose: str = "stand"
    replan_at: float = 0.0
    last_visit: np.ndarray = field(default_factory=lambda: np.zeros(len(GOALS)))
    pose: PoseState = field(default_factory=PoseState)


class Policy:
    """Steps the agent at 10 Hz given the observer's position and velocity on the floor."""

    def __init__(self, body: Body, grid: Grid, free: np.ndarray, places_xy: np.ndarray,
                 rng: np.random.Generator, t0: float = 0.0, cfg: PolicyConfig = PolicyConfig(),
                 start_place: int | None = None, dt: float = 0.1):
        self.body, self.grid, self.free, self.places, self.rng, self.cfg, self.dt = (
            body, grid, free, places_xy, rng, cfg, dt)
        k = int(rng.integers(len(PLACES))) if start_place is None else start_place
        self.state = AgentState(xy=places_xy[k].copy(), yaw=float(rng.uniform(-np.pi, np.pi)), goal=k,
                                goal_xy=places_xy[k].copy())
        self.state.last_visit = t0 - rng.uniform(0.0, 200.0, len(GOALS))
        self.state.last_visit[k] = t0
        self._dwell(k, t0, self.body.pose_at[PLACES[k]])
        self.state.pose = PoseState(**_pose_weights(self.state.dwell_pose))
        self._last_yaw = self.state.yaw

    # ---------------------------------------------------------------- decisions

    def place_probabilities(self, t: float, exclude: int | None = None) -> np.ndarray:
        """Probability of each place being chosen next: base preference times recovered appeal."""
        c = self.cfg
        since = t - self.state.last_visit[: len(PLACES)]
        w = np.array(c.weight) * (1.0 - np.exp(-np.maximum(since, 0.0) / np.array(c.tau)))
        if exclude is not None and exclude < len(PLACES):
            w[exclude] = 0.0
        w = np.maximum(w, 1e-6)
        return w / w.sum()

    def _choose_place(self, t: float):
        st = self.state
        p = self.place_probabilities(t, exclude=st.goal)
        for _ in range(len(PLACES)):
            k = int(self.rng.choice(len(PLACES), p=p))
            if self._go(self.places[k], k, 1, t, detour=self.rng.random() < self.cfg.detour):
                return
            p[k] = 0.0
            if p.sum() == 0:
                break
            p = p / p.sum()
        self._dwell(st.goal, t, "stand", duration=1.0)

    def _go(self, target, goal: int, mode: int, t: float, detour: bool = False) -> bool:
        st = self.state
        path = plan(self.free, self.grid, st.xy, target)
        if path is None:
            return False
        if detour:
            mid = 0.5 * (st.xy + path[-1]) + self.rng.normal(0.0, 0.8, 2)
            first = plan(self.free, self.grid, st.xy, mid)
            second = plan(self.free, self.grid, first[-1], target) if first is not None else None
            if second is not None and path_length(first) + path_length(second) < 2.5 * path_length(path) + 1.0:
                path = np.concatenate([first, second[1:]])
        st.path, st.s, st.mode, st.goal, st.goal_xy = path, 0.0, mode, goal, path[-1].copy()
        base = {1: self.body.walk_speed, 2: self.body.walk_speed, 3: self.body.run_speed}[mode]
        st.cruise = base * float(self.rng.uniform(0.8, 1.2))
        st.replan_at = t + 1.0
        return True

    def _dwell(self, goal: int, t: float, pose: str, duration: float | None = None):
        st = self.state
        if duration is None:
            lo, hi = self.cfg.dwell[goal] if goal < len(PLACES) else (2.0, 5.0)
            duration = float(self.rng.uniform(lo, hi))
        st.mode, st.goal, st.path, st.dwell_end, st.dwell_pose = 0, goal, None, t + duration, pose
        st.goal_xy = st.xy.copy()

    def _flee(self, observer_xy, t: float) -> bool:
        st = self.state
        rows, cols = np.nonzero(self.free)
        cells = self.grid.centre_of(rows, cols)
        d_agent = np.linalg.norm(cells - st.xy, axis=1)
        cand = cells[(d_agent > 1.5) & (d_agent < 4.0)]
        if len(cand) == 0:
            return False
        cand = cand[self.rng.choice(len(cand), size=min(40, len(cand)), replace=False)]
        score = np.linalg.norm(cand - observer_xy, axis=1)
        p = np.exp((score - score.max()) / 0.4)
        for k in self.rng.choice(len(cand), size=min(5, len(cand)), replace=False, p=p / p.sum()):
            if self._go(cand[k], AWAY, 3, t):
                return True
        return False

    # ---------------------------------------------------------------- the step

    def step(self, t: float, observer_xy, observer_vel) -> Labels:
        """Advance by dt: react to the observer, follow the path or dwell, update the body's pose."""
        st, c, dt = self.state, self.cfg, self.dt
        observer_xy, observer_vel = np.asarray(observer_xy, float), np.asarray(observer_vel, float)
        rel = st.xy - observer_xy
        dist = float(np.linalg.norm(rel)) + 1e-9
        towards = float(observer_vel @ rel) / dist  # observer's speed towards the agent
        still = float(np.linalg.norm(observer_vel)) < c.still_speed
        if st.mode != 3 and towards > c.flee_speed and dist < c.flee_range and self._chance(c.flee_rate):
            self._flee(observer_xy, t)
        elif st.mode in (0, 1) and still and dist < c.approach_range:
            social = 1.0 - np.exp(-(t - st.last_visit[OBSERVER]) / c.social_tau)
            if self._chance(c.approach_rate * (1.0 - dist / c.approach_range) * social):
                self._go(observer_xy, OBSERVER, 2, t)
        if st.mode == 2 and t >= st.replan_at and not self._go(observer_xy, OBSERVER, 2, t):
            self._dwell(OBSERVER, t, "stand", 1.0)
        if st.mode == 0:
            st.speed = max(0.0, st.speed - 2.0 * dt)
            if t >= st.dwell_end:
                self._choose_place(t)
        else:
            self._follow(t, observer_xy, dist)
        self._animate(observer_xy, dist)
        return Labels(st.mode, st.goal, st.goal_xy.copy(), t - st.last_visit)

    def _chance(self, rate: float) -> bool:
        return bool(self.rng.random() < 1.0 - np.exp(-rate * self.dt))

    def _follow(self, t: float, observer_xy, dist: float):
        st, dt = self.state, self.dt
        remaining = path_length(st.path) - st.s
        if st.mode == 2:
            remaining = min(remaining, dist - self.cfg.greet_distance)
        target = min(st.cruise, np.sqrt(2 * 1.5 * max(remaining, 0.0)) + 0.05)
        st.speed = float(np.clip(target, st.speed - 2.0 * dt, st.speed + 1.5 * dt))
        st.s += st.speed * dt
        st.xy, tangent = point_along(st.path, st.s)
        turn = wrap_angle(np.arctan2(tangent[1], tangent[0]) - st.yaw)
        st.yaw = float(wrap_angle(st.yaw + np.clip(turn, -4.0 * dt, 4.0 * dt)))
        if remaining - st.speed * dt <= 0.02:  # arrived
            st.last_visit[st.goal] = t
            if st.mode == 1:
                self._dwell(st.goal, t, self.body.pose_at[PLACES[st.goal]])
            elif st.mode == 2:
                self._dwell(OBSERVER, t, self.body.pose_at["observer"])
            else:
                self._dwell(AWAY, t, "stand", float(self.rng.uniform(1.0, 3.0)))

    def _animate(self, observer_xy, dist: float):
        st, dt, p = self.state, self.dt, self.state.pose
        target = _pose_weights(st.dwell_pose if st.mode == 0 and st.speed < 0.05 else "stand")
        a = 1.0 - np.exp(-dt / 0.4)
        for name, w in target.items():
            setattr(p, name, getattr(p, name) + a * (w - getattr(p, name)))
        p.turn, self._last_yaw = float(wrap_angle(st.yaw - self._last_yaw)) / dt, st.yaw
        p.speed = st.speed
        p.phase = (p.phase + 2 * np.pi * st.speed * dt / self.body.stride) % (2 * np.pi)
        p.t += dt
        bearing = np.arctan2(observer_xy[1] - st.xy[1], observer_xy[0] - st.xy[0])
        look = float(np.clip(wrap_angle(bearing - st.yaw), -1.2, 1.2)) if dist < 4.0 else 0.0
        p.look_yaw += a * (look - p.look_yaw)
        p.look_pitch += a * ((0.5 if dist < 2.0 else 0.2) * (look != 0.0) - p.look_pitch)


def _pose_weights(name: str) -> dict:
    return {k: float(k == name) for k in ("sit", "lie", "eat")}
