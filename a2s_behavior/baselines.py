"""The location prior: goals drawn from where the agent has been (the world positions of the
training goals), reached in a straight line at constant speed, facing the way it goes; the body is
the training mean. It knows the place, not the moment: the baseline every learned model must beat.
With ``goal_pool`` > K its K goals are the k-means centres of that many draws, as the learned
models' (``diffusion.goal_pool``)."""

from __future__ import annotations

import numpy as np
import torch

from a2s_behavior.cluster import kmeans
from a2s_behavior.encode import Windows, from_frame, to_frame


class LocationPrior:
    def __init__(self, goals_world: np.ndarray, body_mean: np.ndarray, goal_pool: int = 0):
        self.goals_world, self.body_mean, self.goal_pool = goals_world, body_mean, goal_pool

    @classmethod
    def fit(cls, w: Windows, goal_pool: int = 0) -> LocationPrior:
        goals = from_frame(w.T_world_ego, w.goal[:, None].astype(np.float64))[:, 0]
        return cls(goals, w.body.reshape(-1, w.body.shape[-1]).mean(0), goal_pool)

    def state(self) -> dict:
        return {"goals_world": self.goals_world, "body_mean": self.body_mean}

    @classmethod
    def from_state(cls, s: dict, goal_pool: int = 0) -> LocationPrior:
        return cls(np.asarray(s["goals_world"]), np.asarray(s["body_mean"]), goal_pool)

    def sample(self, w: Windows, idx, k: int, future: int, generator: torch.Generator | None = None,
               goal=None, path=None) -> dict:
        idx = np.asarray(idx)
        seed = int(torch.randint(0, 2**31 - 1, (1,), generator=generator)) if generator is not None else None
        rng = np.random.default_rng(seed)
        B = len(idx)
        if goal is None:
            n = max(k, self.goal_pool)
            picks = self.goals_world[rng.integers(0, len(self.goals_world), B * n)].reshape(B, n, 3)
            if n > k:
                picks = kmeans(torch.as_tensor(picks), k, generator=torch.Generator().manual_seed(seed or 0)).numpy()
            g = to_frame(w.T_world_ego[idx], picks)
        else:
            g = np.repeat(np.asarray(goal)[:, None], k, 1)
        start = w.past[idx, -1, :3].astype(np.float64)[:, None, None]  # (B, 1, 1, 3)
        s = (np.arange(1, future + 1) / future)[None, None, :, None]
        xyz = start + s * (g[:, :, None] - start)
        d = g[:, :, :2] - start[:, :, 0, :2]
        yaw = np.arctan2(d[..., 1], d[..., 0])[..., None].repeat(future, -1)
        p = np.concatenate([xyz, np.cos(yaw)[..., None], np.sin(yaw)[..., None]], -1)
        if path is not None:
            p = np.repeat(np.asarray(path)[:, None], k, 1)
            g = p[:, :, -1, :3]
        body = np.broadcast_to(self.body_mean, (B, k, future, len(self.body_mean)))
        f = lambda x: torch.as_tensor(np.ascontiguousarray(x), dtype=torch.float32)
        return {"goal": f(g), "path": f(p), "body": f(body)}
