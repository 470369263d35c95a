"""The behaviour model: ego-centric codes (ω_s scene, ω_o observer, ω_p past) condition a goal
denoiser, a path ControlUNet controlled by the goal and a body ControlUNet controlled by the path
(goal → path → body). The same codes drive the learned baselines: ``one_stage`` (one denoiser over
path and body; the goal is the path's end) and ``gaussian`` (the same hierarchy, each stage a
Gaussian trained by NLL). Diffusion runs on normalised data (per-channel mean and std of training).
With ``model.goal_stage: hypotheses`` the goal denoiser is replaced by a head that predicts H goals at
once (relaxed winner-takes-all), for best-of-K benchmarks; with ``model.path_stage: hypotheses`` as well,
the head predicts each hypothesis's whole path (its goal is the path's end). The body stage is unchanged."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from a2s_behavior.cluster import kmeans
from a2s_behavior.config import BehaviorConfig
from a2s_behavior.diffusion import Diffusion
from a2s_behavior.encode import place_of
from a2s_behavior.nets import MLP, ControlUNet1D, GoalDenoiser, MapEncoder, SceneEncoder
from a2s_slam.errors import A2SError


class Normalizer(nn.Module):
    """Per-channel mean and std (last axis), kept in the checkpoint."""

    def __init__(self, mean: np.ndarray, std: np.ndarray):
        super().__init__()
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(np.maximum(std, 1e-3), dtype=torch.float32))

    def __call__(self, x):
        return (x - self.mean) / self.std

    def inverse(self, x):
        return x * self.std + self.mean


class Codes(nn.Module):
    """ω = [ω_s, ω_o, ω_p] (and ω_w, the world pose, where ``model.use_place``; ω_h, the history map, where
    ``data.history``), each part switchable (an ablation drops it); at least one dimension."""

    def __init__(self, cfg: BehaviorConfig, past_dim: int, observer_dim: int, scene_channels: int,
                 context_channels: int = 0):
        super().__init__()
        m, d = cfg.model, cfg.model.code_dim
        self.scene = SceneEncoder(scene_channels, d) if m.use_scene else None
        self.observer = MLP(observer_dim, d) if m.use_observer else None
        self.past = MLP(past_dim, d) if m.use_past else None
        self.place = MLP(4, d) if m.use_place else None
        self.history = MapEncoder(context_channels, d) if context_channels else None
        parts = (self.scene, self.observer, self.past, self.place, self.history)
        self.dim = max(1, d * sum(x is not None for x in parts))

    def forward(self, batch: dict) -> torch.Tensor:
        parts = []
        if self.scene is not None:
            parts.append(self.scene(batch["scene"]))
        if self.observer is not None:
            parts.append(self.observer(batch["observer"].flatten(1)))
        if self.past is not None:
            parts.append(self.past(batch["past"].flatten(1)))
        if self.place is not None:
            parts.append(self.place(batch["place"]))
        if self.history is not None:
            parts.append(self.history(batch["context"].float()))
        if not parts:
            return batch["past"].new_zeros(len(batch["past"]), 1)
        return torch.cat(parts, -1)


class BehaviorModel(nn.Module):
    """Learned methods (``cfg.model.method`` hierarchical, one_stage or gaussian)."""

    def __init__(self, cfg: BehaviorConfig, stats: dict):
        super().__init__()
        self.cfg, m, self.stats = cfg, cfg.model, stats
        self.method = m.method
        self.future, self.body_dim = int(stats["future"]), int(stats["body_dim"])
        # body channels constant over the training data (a bone rigid to the root) are not modelled
        self.register_buffer("body_keep", torch.as_tensor(np.nonzero(np.asarray(stats["body_std"]) > 1e-4)[0]))
        self.norm = nn.ModuleDict({k: Normalizer(stats[f"{k}_mean"], stats[f"{k}_std"])
                                   for k in ("goal", "path", "body", "past", "observer") + ("place",) * m.use_place})
        F, D = self.future, len(self.body_keep)
        make = lambda: Codes(cfg, int(stats["past_size"]), int(stats["observer_size"]), int(stats["scene_channels"]),
                             int(stats.get("context_channels", 0)))
        self.hypotheses = m.goal_hypotheses if self.method == "hierarchical" and m.goal_stage == "hypotheses" else 0
        self.path_head = bool(self.hypotheses) and m.path_stage == "hypotheses"
        stages = ("joint",) if self.method == "one_stage" else (
            ("goal",) + (() if self.path_head else ("path",)) + (("body",) if D else ()))
        self.codes = make() if m.shared_codes else None
        self.stage_codes = None if m.shared_codes else nn.ModuleDict({s: make() for s in stages})
        c = (self.codes or self.stage_codes[stages[0]]).dim
        unet = {"base": m.unet_base, "levels": m.unet_levels}
        if self.method == "hierarchical":
            per = F * 5 if self.path_head else 3  # each hypothesis: a whole path, or a goal
            self.goal_net = (MLP(c, per * self.hypotheses, hidden=m.goal_hidden, layers=3) if self.hypotheses
                             else GoalDenoiser(3, c, hidden=m.goal_hidden))
            self.path_net = None if self.path_head else ControlUNet1D(5, c, 3, **unet)
            self.body_net = ControlUNet1D(D, c, 5, **unet) if D else None
        elif self.method == "one_stage":
            self.joint_net = ControlUNet1D(5 + D, c, None, **unet)
        elif self.method == "gaussian":
            h = m.goal_hidden
            self.goal_net = MLP(c, 2 * 3, hidden=h)
            self.path_net = MLP(c + 3, 2 * F * 5, hidden=h)
            self.body_net = MLP(c + F * 5, 2 * F * D, hidden=h) if D else None
        else:
            raise ValueError(f"model.method {self.method!r} is not a learned model")
        d = cfg.diffusion
        self.diffusion = Diffusion(steps=d.steps, schedule=d.schedule)

    # ------------------------------------------------------------------ inputs

    def prepare(self, batch: dict) -> dict:
        """Normalise a batch of windows (tensors from ``Batches``)."""
        out = dict(batch)
        out["past"] = self.norm["past"](batch["past"])
        obs = batch["observer"]
        out["observer"] = torch.cat([self.norm["observer"](obs[..., :3]) * obs[..., 3:], obs[..., 3:]], -1)
        if "place" in self.norm:
            out["place"] = self.norm["place"](batch["place"])
        for k in ("goal", "path", "body"):
            if k in batch:
                out[k] = self.norm[k](batch[k])
        if "body" in out:
            out["body"] = out["body"][..., self.body_keep]
        return out

    def conditions(self, b: dict, repeat: int = 1):
        """(stage, repeat) -> ω of a prepared batch (goal, path, body; joint for the 1-stage model),
        each row repeated ``repeat`` times (default as given here): the shared codes computed once,
        or each stage's own."""
        done = {}

        def cond(stage: str, times: int = repeat) -> torch.Tensor:
            key = "shared" if self.codes is not None else stage
            if key not in done:
                done[key] = self.codes(b) if self.codes is not None else self.stage_codes[stage](b)
            return done[key].repeat_interleave(times, 0) if times > 1 else done[key]
        return cond

    # ------------------------------------------------------------------ training

    def loss(self, batch: dict) -> dict:
        b = self.prepare(batch)
        cond = self.conditions(b)
        drop = self.cfg.diffusion.cond_drop
        if self.method == "hierarchical":
            m = self.cfg.model
            if self.path_head:
                out = {"path": _best_path(self.path_hypotheses(cond("goal")), batch["path"],
                                          final=m.path_final_weight, separate=m.path_best_of == "separate")}
            else:
                goal_ctl = b["goal"][:, None].expand(-1, self.future, -1)
                out = {"goal": (_best_of(self.goal_hypotheses(cond("goal")), batch["goal"]) if self.hypotheses else
                                self.diffusion.loss(self.goal_net, b["goal"], drop_prob=drop, cond=cond("goal"))),
                       "path": self.diffusion.loss(self.path_net, b["path"], drop_prob=drop, cond=cond("path"),
                                                   control=goal_ctl)}
            if self.body_net is not None:
                out["body"] = self.diffusion.loss(self.body_net, b["body"], drop_prob=drop, cond=cond("body"),
                                                  control=b["path"])
            return out
        if self.method == "one_stage":
            x0 = torch.cat([b["path"], b["body"]], -1)
            return {"joint": self.diffusion.loss(self.joint_net, x0, drop_prob=drop, cond=cond("joint"), control=None)}
        out = {"goal": _nll(self.goal_net(cond("goal")), b["goal"]),
               "path": _nll(self.path_net(torch.cat([cond("path"), b["goal"]], -1)), b["path"].flatten(1))}
        if self.body_net is not None:
            out["body"] = _nll(self.body_net(torch.cat([cond("body"), b["path"].flatten(1)], -1)), b["body"].flatten(1))
        return out

    # ------------------------------------------------------------------ sampling

    @torch.no_grad()
    def sample(self, batch: dict, k: int, generator: torch.Generator | None = None, goal=None, path=None,
               sampler: str | None = None, guidance: float | None = None, ddim_steps: int | None = None) -> dict:
        """K behaviours per window: goal (B, K, 3), path (B, K, F, 5), body (B, K, F, D), in the window's
        frame. ``goal`` (B, 3) or ``path`` (B, F, 5) fix that stage and sample the rest."""
        d = self.cfg.diffusion
        opts = {"method": sampler or d.sampler, "guidance": d.guidance if guidance is None else guidance,
                "ddim_steps": ddim_steps or d.ddim_steps, "generator": generator, "clip": d.clip_x0}
        b = self.prepare(batch)
        B, F, D = len(b["past"]), self.future, len(self.body_keep)
        cond = self.conditions(b, k)
        rep = lambda x: x.repeat_interleave(k, 0)
        n_goal = rep(self.norm["goal"](goal)) if goal is not None else None
        n_path = rep(self.norm["path"](path)) if path is not None else None
        if self.method == "one_stage":
            if goal is not None or path is not None:
                raise A2SError("a 1-stage model samples goal, path and body together: it cannot be given a "
                               "goal or a path (use a hierarchical or Gaussian model)")
            x = self.diffusion.sample(self.joint_net, (B * k, F, 5 + D), cond=cond("joint"), control=None, **opts)
            n_path, n_body = x[..., :5], x[..., 5:]
        elif self.method == "hierarchical":
            if self.path_head and n_path is None and n_goal is not None:
                raise A2SError("this model's paths are the hypotheses of its goal head (model.path_stage "
                               "hypotheses): it cannot sample a path to a given goal; give the path, or use a "
                               "model with path_stage diffusion")
            if self.path_head and n_path is None:
                n_path = self._paths(cond, B, k, generator)
            if n_path is None and n_goal is None:
                n_goal = self._goals(cond, B, k, opts, generator)
            if n_path is None:
                ctl = n_goal[:, None].expand(-1, F, -1)
                n_path = self.diffusion.sample(self.path_net, (B * k, F, 5), cond=cond("path"), control=ctl, **opts)
            n_body = (self.diffusion.sample(self.body_net, (B * k, F, D), cond=cond("body"), control=n_path, **opts)
                      if self.body_net is not None else n_path.new_zeros(B * k, F, 0))
        else:  # gaussian
            if n_path is None and n_goal is None:
                n_goal = self._goals(cond, B, k, opts, generator)
            if n_path is None:
                n_path = _draw(self.path_net(torch.cat([cond("path"), n_goal], -1)), generator).view(B * k, F, 5)
            n_body = (_draw(self.body_net(torch.cat([cond("body"), n_path.flatten(1)], -1)), generator)
                      .view(B * k, F, D) if self.body_net is not None else n_path.new_zeros(B * k, F, 0))
        p = self.norm["path"].inverse(n_path)
        if goal is not None:
            g = rep(goal)
        elif n_goal is None or path is not None:  # 1-stage, or a given path: the goal is where it ends
            g = p[:, -1, :3]
        else:
            g = self.norm["goal"].inverse(n_goal)
        full = n_body.new_zeros(B * k, F, self.body_dim)
        full[..., self.body_keep] = n_body
        body = self.norm["body"].inverse(full)
        return {"goal": g.view(B, k, 3), "path": p.view(B, k, F, 5), "body": body.view(B, k, F, self.body_dim)}

    def goal_hypotheses(self, omega: torch.Tensor) -> torch.Tensor:
        """(B, H, 3) the goal head's hypotheses (metres, the window's frame) for codes ``omega`` (B, C)."""
        if self.path_head:
            return self.path_hypotheses(omega)[:, :, -1, :3]
        return self.norm["goal"].inverse(self.goal_net(omega).view(len(omega), self.hypotheses, 3))

    def path_hypotheses(self, omega: torch.Tensor) -> torch.Tensor:
        """(B, H, F, 5) a path head's hypotheses (positions in metres and headings, the window's frame)."""
        return self.norm["path"].inverse(self.goal_net(omega).view(len(omega), self.hypotheses, self.future, 5))

    def _paths(self, cond, B: int, k: int, generator) -> torch.Tensor:
        """K normalised paths of a path head for each of B windows (B * K, F, 5): its hypotheses, or for
        fewer, the hypothesis nearest each k-means centre of their positions (a medoid: a path the head
        predicted, headings included)."""
        self._at_most_hypotheses(k, "paths")
        paths = self.path_hypotheses(cond("goal", 1))  # (B, H, F, 5)
        if k < self.hypotheses:
            flat = paths[..., :3].flatten(2)
            centres = kmeans(flat, k, generator=generator)
            nearest = torch.cdist(centres, flat).argmin(-1)  # (B, k)
            paths = paths[torch.arange(B)[:, None], nearest]
        return self.norm["path"](paths).reshape(B * k, self.future, 5)

    def _at_most_hypotheses(self, k: int, what: str) -> None:
        if k > self.hypotheses:
            raise A2SError(f"this model predicts model.goal_hypotheses = {self.hypotheses} {what} per window: it "
                           f"cannot give K = {k} (ask for at most {self.hypotheses}, or train with more)")

    def _goals(self, cond, B: int, k: int, opts: dict, generator) -> torch.Tensor:
        """K normalised goals for each of B windows (B * K, 3), ω from ``cond`` (``conditions``):
        sampled, or the k-means centres (in metres) of a pool of ``diffusion.goal_pool`` samples; with a
        hypotheses head, its hypotheses (or the k-means centres of them, for fewer)."""
        d = self.cfg.diffusion
        if self.hypotheses:
            self._at_most_hypotheses(k, "goals")
            goals = self.goal_hypotheses(cond("goal", 1))
            if k < self.hypotheses:
                goals = kmeans(goals, k, generator=generator)
            return self.norm["goal"](goals).reshape(B * k, 3)
        n = max(k, d.goal_pool)
        omega = cond("goal", n)
        if self.method == "gaussian":
            goals = _draw(self.goal_net(omega), generator)
        else:
            goals = self.diffusion.sample(self.goal_net, (B * n, 3), cond=omega, **{**opts, "method": d.goal_sampler})
        if n == k:
            return goals
        centres = kmeans(self.norm["goal"].inverse(goals).view(B, n, 3), k, generator=generator)
        return self.norm["goal"](centres).view(B * k, 3)


def _best_of(goals: torch.Tensor, goal: torch.Tensor, relax: float = 0.05) -> torch.Tensor:
    """Relaxed winner-takes-all loss (Rupprecht et al., ICCV 2017) of hypotheses ``goals`` (B, H, 3) for the
    true ``goal`` (B, 3), in metres: the distance of the nearest hypothesis, plus ``relax`` times the mean
    distance of all (so that none is left where no goal ever falls)."""
    d = (goals - goal[:, None]).norm(dim=-1)
    return (1 - relax) * d.min(1).values.mean() + relax * d.mean()


def _best_path(paths: torch.Tensor, path: torch.Tensor, relax: float = 0.05, final: float = 1.0,
               separate: bool = False) -> torch.Tensor:
    """The relaxed winner-takes-all loss of ``_best_of`` for whole-path hypotheses ``paths`` (B, H, F, 5)
    against the true ``path`` (B, F, 5). A hypothesis's cost is its mean plus ``final`` × its final
    position error (metres: the ADE and FDE that best-of-K scores) plus its mean heading error (the
    chord between the (cos, sin) pairs, about radians); the nearest in position is the winner. With
    ``separate``, the hypothesis of least ADE (and its heading) and the one of least FDE win apart:
    the loss is then the sum of the two best-of-K errors themselves."""
    pos = (paths[..., :3] - path[:, None, :, :3]).norm(dim=-1)  # (B, H, F)
    ade, fde = pos.mean(-1), pos[..., -1]
    heading = (paths[..., 3:] - path[:, None, :, 3:]).norm(dim=-1).mean(-1)
    rows, cost = torch.arange(len(pos)), ade + heading + final * fde
    if separate:
        a, f = ade.argmin(1), fde.argmin(1)
        best = ade[rows, a] + heading[rows, a] + final * fde[rows, f]
    else:
        best = cost[rows, (ade + final * fde).argmin(1)]
    return (1 - relax) * best.mean() + relax * cost.mean()


def _nll(out: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Gaussian negative log-likelihood of ``x`` under (mean, log variance) = ``out`` split in halves."""
    mean, logvar = out.chunk(2, -1)
    logvar = logvar.clamp(-8, 6)
    return 0.5 * (logvar + (x - mean) ** 2 / logvar.exp()).mean()


def _draw(out: torch.Tensor, generator) -> torch.Tensor:
    mean, logvar = out.chunk(2, -1)
    noise = torch.randn(mean.shape, generator=generator)
    return mean + (0.5 * logvar.clamp(-8, 6)).exp() * noise


def window_stats(w, cfg: BehaviorConfig, scene_channels: int) -> dict:
    """What the model needs to know of its data: sizes and normalisation (kept in the checkpoint)."""
    obs = w.observer[..., :3][w.observer[..., 3] > 0]
    obs = obs if len(obs) else np.zeros((1, 3), np.float32)
    stats = {"future": w.path.shape[1], "body_dim": w.body.shape[-1], "past_size": w.past[0].size,
             "observer_size": w.observer[0].size, "scene_channels": scene_channels,
             "observer_mean": np.zeros(3), "observer_std": np.full(3, obs.std() + 1e-3)}
    for key, x in (("goal", w.goal), ("path", w.path), ("body", w.body), ("past", w.past)):
        flat = x.reshape(-1, x.shape[-1]) if x.shape[-1] else np.zeros((1, 0))
        stats[f"{key}_mean"], stats[f"{key}_std"] = flat.mean(0), flat.std(0)
    if cfg.model.use_place:
        place = place_of(w.T_world_now)
        stats["place_mean"], stats["place_std"] = place.mean(0), place.std(0)
    if cfg.data.history:
        if w.context is None or w.context.ndim != 4:
            raise A2SError(f"data.history is on but the {cfg.data.dataset} windows have no history map (the eth-ucy "
                           "adapter makes one; a motion file carries one as 'context', (N, C, H, W)): set "
                           "data.history=false")
        stats["context_channels"] = w.context.shape[1]
    return stats
