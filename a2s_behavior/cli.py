"""``a2s-behavior train|eval|sample|predict``: learn behaviour from motion, measure it, use it."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from a2s_behavior import datasets
from a2s_behavior.baselines import LocationPrior
from a2s_behavior.config import VARIANTS, BehaviorConfig, variant
from a2s_behavior.data import heading_of, load_motion
from a2s_behavior.encode import Windows, from_frame, make_windows, to_frame, window_at
from a2s_behavior.evaluate import (
    METRICS,
    evaluate_row,
    final_error,
    path_error,
    sample_method,
)
from a2s_behavior.train import CHECKPOINT, Batches, load, sampled_as, train
from a2s_slam.cli import add_config_args, run_command
from a2s_slam.config import load_config
from a2s_slam.errors import A2SError
from a2s_slam.log import log, out, setup_logging


def usable_motions(cfg: BehaviorConfig, motions):
    """The motions windows are cut from: all of them, except that ETH/UCY and the dog skip their tracks
    shorter than one window (elsewhere ``check_motion`` refuses a short track, naming its file)."""
    if not motions:
        raise A2SError(f"no {cfg.data.dataset} motions to cut windows from"
                       + (" (data.train_files / data.test_files is empty: list the motion .npz files)"
                          if cfg.data.dataset == "motion" else ""))
    if cfg.data.dataset not in datasets.SKIP_SHORT:
        return motions
    kept = datasets.usable(motions, cfg.data.past + cfg.data.future)
    if not kept:
        raise A2SError(f"no track of the {cfg.data.dataset} dataset is as long as one window "
                       f"({cfg.data.past + cfg.data.future} frames)")
    return kept


def windows_of(cfg: BehaviorConfig, motions, stride: int | None = None) -> Windows:
    spec = cfg.spec()
    if stride is not None:
        spec = replace(spec, stride=stride)
    return make_windows(motions, spec, cfg.data.max_observers)


def test_windows(cfg: BehaviorConfig, test) -> Windows:
    """Every test window (stride 1); ETH/UCY: exactly the standard protocol's windows (``eval.test_windows``)."""
    return keyed_test_windows(cfg, test)[0]


def keyed_test_windows(cfg: BehaviorConfig, test) -> tuple[Windows, list | None]:
    """``test_windows`` and, for ETH/UCY, each window's (file stem, pedestrian id, frame id)."""
    motions = usable_motions(cfg, test)
    w = windows_of(cfg, motions, stride=1)
    if cfg.data.dataset != "eth-ucy":
        return w, None
    keep = datasets.eth_ucy_test_keys(cfg.data, cfg.eval.test_windows)
    keys = datasets.eth_ucy_window_keys(motions, w)
    idx = [i for i, k in enumerate(keys) if k in keep]
    return w.take(idx), [keys[i] for i in idx]


def fit(cfg: BehaviorConfig, out_dir: Path, train_motions=None):
    """Train (or resume, or reuse a finished) model of ``cfg`` in ``out_dir``."""
    if train_motions is None:
        train_motions, _ = datasets.load_split(cfg.data)
    return train(cfg, windows_of(cfg, usable_motions(cfg, train_motions)), out_dir)


@run_command
def main(argv=None):
    p = argparse.ArgumentParser(prog="a2s-behavior", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train one method on the config's dataset")
    t.add_argument("--out", type=Path, required=True, help="folder of the checkpoint and its resolved config")
    t.add_argument("--method", default="ours", choices=list(VARIANTS), help="a row of the evaluation table")
    add_config_args(t, "behavior.yaml")
    e = sub.add_parser("eval", help="train (or reuse) and evaluate methods: minADE over K, mean ± std over trials")
    e.add_argument("--out", type=Path, required=True, help="folder: one subfolder per method, eval.json")
    e.add_argument("--methods", default=",".join(VARIANTS), help="comma-separated rows (default: all)")
    e.add_argument("--no-control", action="store_true", help="skip the control table (path | goal, body | path)")
    add_config_args(e, "behavior.yaml")
    s = sub.add_parser("sample", help="sample behaviours of a trained model at one frame of a motion file")
    s.add_argument("--checkpoint", type=Path, required=True)
    s.add_argument("--motion", type=Path, required=True, help="a motion .npz (docs/formats.md)")
    s.add_argument("--frame", type=int, required=True, help="the current frame (the last one observed)")
    s.add_argument("--k", type=int, default=16)
    s.add_argument("--goal", type=float, nargs=3, metavar=("X", "Y", "Z"), help="fix the goal (world frame)")
    s.add_argument("--sampler", choices=["ddpm", "ddim"])
    s.add_argument("--out", type=Path, required=True, help="samples .npz, world frame")
    s.add_argument("-v", "--verbose", action="store_true")
    r = sub.add_parser("predict", help="ETH/UCY: best-of-K predictions of every standard test window")
    r.add_argument("--dataset", choices=["eth-ucy"], default="eth-ucy")
    r.add_argument("--scene", required=True, choices=["eth", "hotel", "univ", "zara1", "zara2"])
    r.add_argument("--k", type=int, default=20)
    r.add_argument("--checkpoint", type=Path, help="a trained model (default: train or reuse the cached one)")
    r.add_argument("--cache", type=Path, default=Path("bench/work/behavior-eth-ucy"),
                   help="where the leave-one-out models are kept")
    r.add_argument("--out", type=Path, required=True, help="the .npz to write")
    add_config_args(r, "behavior-eth-ucy.yaml")
    d = sub.add_parser("demo", help="the demo's stage: train on a synthetic world's ground truth (its last video "
                       "held out), sample behaviours along the held-out video, write a rerun recording")
    d.add_argument("--world", type=Path, required=True, help="a folder written by a2s-synth")
    d.add_argument("--out", type=Path, required=True, help="folder for the model and behaviour.rrd")
    d.add_argument("--every", type=float, default=2.0, help="seconds between sampled frames")
    d.add_argument("--k", type=int, default=8)
    add_config_args(d, "behavior-demo.yaml")
    args = p.parse_args(argv)
    setup_logging(args.verbose)
    {"train": train_cmd, "eval": eval_cmd, "sample": sample_cmd, "predict": predict_cmd,
     "demo": demo_cmd}[args.command](args)


def _config(args, default: str) -> BehaviorConfig:
    """--config, else ``default`` from ./configs or the repository's configs/, else the defaults."""
    shipped = [d / default for d in (Path("configs"), Path(__file__).resolve().parents[1] / "configs")]
    path = args.config or next((f for f in shipped if f.exists()), None)
    return load_config(BehaviorConfig, path, args.overrides)


def train_cmd(args):
    cfg = variant(_config(args, "behavior.yaml"), args.method)
    fit(cfg, args.out)
    out.print(f"checkpoint: {args.out / CHECKPOINT}  (config: {args.out / 'config.yaml'})")


def eval_cmd(args):
    cfg = _config(args, "behavior.yaml")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    for m in methods:
        variant(cfg, m)  # unknown names fail before any training
    train_motions, test_motions = datasets.load_split(cfg.data)
    usable_motions(cfg, test_motions)  # no test data stops here, before any training
    results = {"config": cfg.model_dump(mode="json"), "methods": {}}
    path = args.out / "eval.json"
    if path.exists():  # rows of an earlier run are kept beside the new ones only if it had this config
        earlier = json.loads(path.read_text())
        if earlier.get("config") == results["config"]:
            results["methods"] = earlier.get("methods", {})
        elif earlier.get("methods"):
            log.info(f"{path}: its rows ({', '.join(earlier['methods'])}) are of another config; replacing them")
    for name in methods:
        c = variant(cfg, name)
        model = fit(c, args.out / name, train_motions)
        w = test_windows(c, test_motions)
        b = Batches(w, c.spec(), c.model.use_scene)
        row = evaluate_row(model, c, w, b, control=not args.no_control)
        results["methods"][name] = row
        args.out.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(results, indent=1))
        log.info(f"{name}: " + ", ".join(f"{m} {row['free'][m]['mean']:.3f}" for m in METRICS))
    out.print(table(results["methods"]))
    out.print(f"results: {path}")


def table(methods: dict) -> str:
    """The evaluation table in the reference's layout (minADE, mean ± std over trials)."""
    lines = ["| method | goal (m) | path (m) | orientation (rad) | body |", "|---|---|---|---|---|"]
    for name, row in methods.items():
        f = row["free"]
        lines.append(f"| {name} | " + " | ".join(f"{f[m]['mean']:.3f} ± {f[m]['std']:.3f}" for m in METRICS) + " |")
    lines += ["", "| control | path given goal (m) | body given path |", "|---|---|---|"]
    for name, row in methods.items():
        if "body_given_path" in row:
            given_goal = f"{row['path_given_goal']['path']['mean']:.3f}" if "path_given_goal" in row else "—"
            lines.append(f"| {name} | {given_goal} | {row['body_given_path']['body']['mean']:.3f} |")
    return "\n".join(lines)


def sample_cmd(args):
    model = load(args.checkpoint)
    if isinstance(model, LocationPrior):
        raise A2SError(f"{args.checkpoint}: a location prior has no config to cut a window with; "
                       "'a2s-behavior eval --methods location_prior' evaluates it")
    cfg = model.cfg
    spec = cfg.spec()
    w = window_at(load_motion(args.motion), args.frame, spec, cfg.data.max_observers)
    batch = Batches(w, spec, cfg.model.use_scene)(np.arange(1))
    T = w.T_world_ego
    goal = (torch.as_tensor(to_frame(T, np.array([[args.goal]]))[:, 0], dtype=torch.float32)
            if args.goal is not None else None)
    opts = {"sampler": args.sampler} if args.sampler else {}
    s = {k: v[0].numpy().astype(np.float64) for k, v in
         model.sample(batch, args.k, torch.Generator().manual_seed(0), goal=goal, **opts).items()}
    np.savez(args.out, goal=from_frame(T, s["goal"][None])[0],
             path=from_frame(np.repeat(T, args.k, 0), s["path"][..., :3]),
             heading=np.arctan2(s["path"][..., 4], s["path"][..., 3]) + heading_of(T)[0], body=s["body"],
             frame=args.frame, T_world_ego=T[0], timestamps=(np.arange(1, spec.future + 1)) / spec.fps)
    out.print(f"{args.k} behaviours from frame {args.frame} of {args.motion}: {args.out}")


def demo_cmd(args):
    from a2s_behavior.viz import record_behaviour

    cfg = _config(args, "behavior-demo.yaml")
    cfg.data.dataset, cfg.data.root = "synthetic", str(args.world)
    train_motions, test_motions = datasets.load_split(cfg.data)
    model = fit(cfg, args.out / "model", train_motions)
    m = test_motions[-1]
    spec = cfg.spec()
    samples = {}
    for t in range(spec.past - 1, len(m) - 1, max(1, round(args.every * spec.fps))):
        w = window_at(m, t, spec, cfg.data.max_observers)
        s = model.sample(Batches(w, spec, cfg.model.use_scene)(np.arange(1)), args.k, torch.Generator().manual_seed(t))
        T = np.repeat(w.T_world_ego, args.k, 0)
        samples[t] = {"goal": from_frame(T, s["goal"][0].numpy()[:, None].astype(np.float64))[:, 0],
                      "path": from_frame(T, s["path"][0, ..., :3].numpy().astype(np.float64))}
    rrd = record_behaviour(m, samples, args.out / "behaviour.rrd")
    out.print(f"behaviour: model {args.out / 'model'}, {len(samples)} x {args.k} behaviours sampled along "
              f"{m.name} (held out): {rrd}")


def predict_cmd(args):
    cfg = _config(args, "behavior-eth-ucy.yaml")
    if cfg.data.dataset != args.dataset:
        raise A2SError(f"predict is for {args.dataset}, but the config has data.dataset: {cfg.data.dataset} "
                       f"(use configs/behavior-{args.dataset}.yaml)")
    cfg.data.scene = args.scene
    if args.checkpoint:  # it samples as the config says (--set diffusion.goal_pool=...); its windows as trained
        model = load(args.checkpoint)
        if isinstance(model, LocationPrior) or model.cfg.data.dataset != args.dataset:
            raise A2SError(f"{args.checkpoint}: not a trained {args.dataset} model")
        if model.cfg.data.scene != args.scene:
            raise A2SError(f"{args.checkpoint} was trained with '{model.cfg.data.scene}' held out, not "
                           f"'{args.scene}': it may have seen these test windows")
        cfg = cfg.model_copy(update={"data": model.cfg.data.model_copy(update={"root": cfg.data.root}),
                                     "model": model.cfg.model})
        model = sampled_as(model, cfg)
    train_motions, test_motions = datasets.load_split(cfg.data)
    if not args.checkpoint:
        model = fit(cfg, args.cache / args.scene, train_motions)
    w, keys = keyed_test_windows(cfg, test_motions)
    b = Batches(w, cfg.spec(), cfg.model.use_scene)
    s = sample_method(model, w, np.arange(len(w)), b, args.k, torch.Generator().manual_seed(0))
    T = w.T_world_ego
    n, k, F = len(w), args.k, cfg.data.future
    samples = from_frame(np.repeat(T, k, 0), s["path"][..., :3].reshape(n * k, F, 3).astype(np.float64))
    past = from_frame(T, w.past[..., :3].astype(np.float64))[..., :2]
    future = from_frame(T, w.path[..., :3].astype(np.float64))[..., :2]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(args.out, frame_id=np.array([k_[2] for k_ in keys]), agent_id=np.array([k_[1] for k_ in keys]),
             source_file=np.array([k_[0] for k_ in keys]), past=past, future=future,
             samples=samples.reshape(n, k, F, 3)[..., :2])
    out.print(f"{args.scene}: {n} windows, best-of-{k} ADE {path_error(s['path'], w.path).mean():.3f} m, "
              f"FDE {final_error(s['path'], w.path).mean():.3f} m -> {args.out}")
