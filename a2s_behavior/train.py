"""Training: batches of encoded windows, Adam with a cosine schedule, checkpoints that resume and
that load for sampling without the training data (config, normalisation and weights in one file)."""

from __future__ import annotations

import hashlib
import io
import json
import os
from pathlib import Path

import numpy as np
import torch
from pydantic import ValidationError

from a2s_behavior.adapters import eth_ucy
from a2s_behavior.baselines import LocationPrior
from a2s_behavior.config import BehaviorConfig
from a2s_behavior.datasets import data_version
from a2s_behavior.encode import Windows, WindowSpec, crop_scenes, place_of
from a2s_behavior.model import BehaviorModel, window_stats
from a2s_slam.config import dump
from a2s_slam.errors import A2SError
from a2s_slam.log import log, progress

CHECKPOINT = "checkpoint.pt"


class Batches:
    """Tensors of windows ``idx``; the scene crops are computed once and kept when they fit: as uint8
    for occupancy alone (in [0, 1]), as float16 with feature channels (any value)."""

    def __init__(self, w: Windows, spec: WindowSpec, use_scene: bool, cache_limit_bytes: float = 1.5e9):
        self.w, self.spec, self.use_scene = w, spec, use_scene
        self.channels = next((s.channels().shape[0] for s in w.scenes if s is not None), 1)
        self.cache = None
        dtype = torch.uint8 if self.channels == 1 else torch.float16
        size = len(w) * self.channels * int(np.prod(spec.crop_cells)) * dtype.itemsize
        if use_scene and size <= cache_limit_bytes and any(s is not None for s in w.scenes):
            self.cache = torch.empty((len(w), self.channels, *spec.crop_cells), dtype=dtype)
            chunks = np.array_split(np.arange(len(w)), max(1, len(w) // 256))
            with progress() as bar:
                task = bar.add_task("scene crops", total=len(w))
                for idx in chunks:
                    crop = crop_scenes(self.w, idx, spec, self.channels)
                    cells = (crop.clamp(0, 1) * 255).round() if dtype == torch.uint8 else crop
                    self.cache[torch.from_numpy(idx)] = cells.to(dtype)
                    bar.advance(task, len(idx))

    def __call__(self, idx) -> dict:
        idx = np.asarray(idx)
        w = self.w
        out = {k: torch.from_numpy(getattr(w, k)[idx]) for k in ("past", "path", "body", "observer")}
        out["goal"] = out["path"][:, -1, :3].clone()
        out["place"] = torch.from_numpy(place_of(w.T_world_now[idx]))
        if w.context is not None:
            out["context"] = torch.from_numpy(w.context[idx])
        if self.use_scene:
            if self.cache is None:
                out["scene"] = crop_scenes(w, idx, self.spec, self.channels)
            else:
                crop = self.cache[torch.from_numpy(idx)].float()
                out["scene"] = crop / 255 if self.cache.dtype == torch.uint8 else crop
        return out


def augment(batch: dict, cfg: BehaviorConfig, rng: np.random.Generator) -> dict:
    """``cfg.train``'s mirror and speed scaling applied to a batch from ``Batches`` (ego frame:
    past and path (x, y, z, cos, sin), observers (x, y, z, present), history maps); the goal follows
    the path."""
    t = cfg.train
    if not t.augments:
        return batch
    n = len(batch["past"])
    flip = torch.from_numpy(np.where(rng.random(n) < 0.5, -1.0, 1.0) if t.mirror else np.ones(n)).float()
    scale = torch.from_numpy(np.exp(rng.uniform(-1, 1, n) * np.log(t.speed_scale))).float()
    xyz = torch.stack([scale, scale * flip, scale], -1)
    out = dict(batch)
    for key in ("past", "path"):
        x = batch[key].clone()
        x[..., :3] *= xyz[:, None]
        x[..., 4] *= flip[:, None]
        out[key] = x
    obs = batch["observer"].clone()
    obs[..., :3] *= xyz[:, None, None]
    out["observer"] = obs
    out["goal"] = out["path"][:, -1, :3].clone()
    if "context" in batch:
        out["context"] = eth_ucy.mirror_and_scale_maps(batch["context"], flip, scale)
    return out


def clutter(batch: dict, windows: Windows, cfg: BehaviorConfig, rng: np.random.Generator) -> dict:
    """``cfg.train.clutter``: each window's history map, with that probability, overlaid (cellwise
    maximum) with the map of another of the training ``windows``."""
    if not cfg.train.clutter:
        return batch
    other = torch.from_numpy(windows.context[rng.choice(len(windows), len(batch["context"]))])
    pick = torch.from_numpy(rng.random(len(other)) < cfg.train.clutter)[:, None, None, None]
    return {**batch, "context": torch.where(pick, torch.maximum(batch["context"], other), batch["context"])}


def optimizer(params, cfg: BehaviorConfig):
    """AdamW and its one-cycle schedule over ``cfg.train.steps`` (warm-up 5 %, cosine decay). Under 40
    steps the warm-up is two steps (torch divides by zero when it is exactly one, as 5 % of 20 is), and
    none under 3."""
    n = cfg.train.steps
    warm_up = 0.05 if n >= 40 else 2 / n if n >= 3 else 0.0
    opt = torch.optim.AdamW(params, lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)
    return opt, torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.train.lr, total_steps=n,
                                                    pct_start=warm_up, anneal_strategy="cos")


def train(cfg: BehaviorConfig, windows: Windows, out_dir: str | Path, resume: bool = True):
    """Train ``cfg.model.method`` on ``windows``; writes ``out_dir/config.yaml`` and the checkpoint
    (every ``train.checkpoint_every`` steps and at the end). A checkpoint of the same config resumes."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.yaml").write_text(dump(cfg))
    spec = cfg.spec()
    if cfg.model.method == "location_prior":
        prior = LocationPrior.fit(windows, cfg.diffusion.goal_pool)
        _save(out_dir / CHECKPOINT, {"config": cfg.model_dump(mode="json"), "prior": prior.state(), "step": 0,
                                     "data_version": data_version(cfg.data.dataset)})
        return prior
    if cfg.train.augments:
        m = cfg.model
        refused = [why for why, on in (("model.use_scene", m.use_scene), ("model.use_place", m.use_place),
                                       ("model.frame=world", m.frame == "world"),
                                       ("a body in the data", windows.body.shape[-1] > 0)) if on]
        if refused:
            raise A2SError("train.mirror and train.speed_scale flip and scale a window about its ego frame, which "
                           "a scene, a world place, the world frame or a skeleton does not allow "
                           f"({', '.join(refused)}): turn those off, or set train.mirror=false and train.speed_scale=1")
        maps = (1 + eth_ucy.HISTORY_DIRECTIONS, eth_ucy.HISTORY_CELLS, eth_ucy.HISTORY_CELLS)
        if cfg.data.history and windows.context is not None and windows.context.shape[1:] != maps:
            raise A2SError(f"train.mirror and train.speed_scale flip and scale history maps laid out as the eth-ucy "
                           f"adapter makes them ({' x '.join(map(str, maps))}: density and {maps[0] - 1} "
                           f"directions on cells of {eth_ucy.HISTORY_CELL_M} m), but these windows' maps are "
                           f"{' x '.join(map(str, windows.context.shape[1:]))}: set train.mirror=false and "
                           "train.speed_scale=1, or data.history=false")
    if cfg.train.clutter and not cfg.data.history:
        raise A2SError(f"train.clutter={cfg.train.clutter:g} overlays history maps, but data.history is off: "
                       "turn it on, or set train.clutter=0")
    torch.manual_seed(cfg.train.seed)
    batches = Batches(windows, spec, cfg.model.use_scene)
    model = BehaviorModel(cfg, window_stats(windows, cfg, batches.channels))
    opt, sched = optimizer(model.parameters(), cfg)
    step, path, digest = 0, out_dir / CHECKPOINT, data_digest(windows)
    if resume and path.exists():
        ck = torch.load(path, weights_only=False)
        if _trained_as(ck) != training_hash(cfg) or "optimizer" not in ck:
            log.info(f"{path} was trained with another config: starting again")
        elif ck.get("data_digest") != digest:
            log.info(f"{path} was trained on other windows than these {len(windows)}: starting again")
        else:
            model.load_state_dict(ck["state"])
            opt.load_state_dict(ck["optimizer"])
            sched.load_state_dict(ck["scheduler"])
            step = ck["step"]
            log.info(f"resuming {path} at step {step} of {cfg.train.steps}")
    rng = np.random.default_rng(cfg.train.seed + step)
    model.train()
    with progress() as bar:
        task = bar.add_task(f"train {cfg.model.method}", total=cfg.train.steps, completed=step)
        while step < cfg.train.steps:
            batch = clutter(batches(rng.choice(len(windows), cfg.train.batch)), windows, cfg, rng)
            losses = model.loss(augment(batch, cfg, rng))
            total = sum(losses.values())
            opt.zero_grad(set_to_none=True)
            total.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            sched.step()
            step += 1
            bar.update(task, completed=step,
                       description=f"train {cfg.model.method} " + " ".join(f"{k} {v.item():.3f}"
                                                                           for k, v in losses.items()))
            if step % cfg.train.checkpoint_every == 0 or step == cfg.train.steps:
                _save(path, {"config": cfg.model_dump(mode="json"), "config_hash": training_hash(cfg), "step": step,
                             "data_version": data_version(cfg.data.dataset), "data_digest": digest,
                             "stats": model.stats, "state": model.state_dict(), "optimizer": opt.state_dict(),
                             "scheduler": sched.state_dict()})
    model.eval()
    return model


def data_digest(w: Windows) -> str:
    """A fingerprint of the training windows (their arrays' shapes and bytes, and their motions' scene
    grids): a checkpoint resumes or is reused only on the windows it was trained on, not on other data
    written to the same folder."""
    h = hashlib.blake2b(digest_size=8)
    grids = [a for s in {id(s): s for s in w.scenes if s is not None}.values()
             for a in (s.channels(), np.asarray(s.origin, float), np.float64(s.voxel))]
    context = () if w.context is None else (w.context,)
    for a in (w.past, w.path, w.body, w.observer, w.T_world_ego, w.T_world_now, w.motion, w.frame, *grids, *context):
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.data)
    return h.hexdigest()


SAMPLING_ONLY = {"eval": None,
                 "diffusion": ("guidance", "sampler", "goal_sampler", "ddim_steps", "clip_x0", "goal_pool")}


def training_hash(cfg: BehaviorConfig) -> str:
    """The hash of what training depends on: a checkpoint stays valid when only how it is sampled or
    evaluated changes (``SAMPLING_ONLY``), or a key that the trained stages do not read
    (``model.goal_hypotheses`` under a goal denoiser, ``path_final_weight`` and ``path_best_of`` without a
    path head)."""
    tree = cfg.model_dump(mode="json")
    for section, keys in SAMPLING_ONLY.items():
        for k in keys or list(tree[section]):
            tree[section].pop(k)
    heads = cfg.model.method == "hierarchical" and cfg.model.goal_stage == "hypotheses"
    if not heads:
        tree["model"].pop("goal_hypotheses")
    if not (heads and cfg.model.path_stage == "hypotheses"):
        tree["model"].pop("path_final_weight")
        tree["model"].pop("path_best_of")
    return hashlib.sha256(json.dumps(tree, sort_keys=True).encode()).hexdigest()[:16]


def _trained_as(ck: dict) -> str | None:
    """The training hash of a checkpoint's own config, recomputed: a checkpoint stays valid when a
    later version adds a sampling-only key or a key whose default is the old behaviour (the hash
    stored beside it would not); None when the config no longer validates (a key was removed) or its
    data came from an older version of the dataset's adapter (``datasets.DATA_VERSION``)."""
    try:
        cfg = BehaviorConfig.model_validate(ck["config"])
    except ValidationError:
        return None
    trained, now = _data_versions(ck, cfg)
    return training_hash(cfg) if trained == now else None


def _data_versions(ck: dict, cfg: BehaviorConfig) -> tuple[int, int]:
    """(the adapter version a checkpoint's windows came from, the current one) for its dataset."""
    return ck.get("data_version", 1), data_version(cfg.data.dataset)


def sampled_as(model, cfg: BehaviorConfig):
    """``model`` (trained, or a location prior) set to sample as ``cfg`` says: its sampling-only
    diffusion keys (``SAMPLING_ONLY``) replace the checkpoint's; what it was trained with stays."""
    if isinstance(model, LocationPrior):
        model.goal_pool = cfg.diffusion.goal_pool
        return model
    for key in SAMPLING_ONLY["diffusion"]:
        setattr(model.cfg.diffusion, key, getattr(cfg.diffusion, key))
    return model


def load(path: str | Path):
    """A trained model (or location prior) from its checkpoint, ready to sample; no data needed."""
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT
    if not path.exists():
        raise A2SError(f"{path}: no checkpoint; train one with 'a2s-behavior train --out {path.parent}'")
    ck = torch.load(path, weights_only=False)
    cfg = BehaviorConfig.model_validate(ck["config"])
    trained, now = _data_versions(ck, cfg)
    if trained != now:
        raise A2SError(f"{path}: trained on {cfg.data.dataset} windows of an older adapter (data version "
                       f"{trained}, now {now}: its inputs are cut differently); train it again with "
                       f"'a2s-behavior train --out {path.parent}' and the config in {path.parent / 'config.yaml'}")
    if "prior" in ck:
        return LocationPrior.from_state(ck["prior"], cfg.diffusion.goal_pool)
    model = BehaviorModel(cfg, ck["stats"])
    model.load_state_dict(ck["state"])
    model.eval()
    return model


def _save(path: Path, obj: dict):
    buf = io.BytesIO()
    torch.save(obj, buf)
    tmp = path.with_name(f".tmp_{path.name}")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)

