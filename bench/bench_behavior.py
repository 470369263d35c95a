"""Behaviour benchmarks: the evaluation table on the synthetic world, ETH/UCY leave-one-out, the dog's
body given its path, and sampling speed. Each trains (or reuses, under bench/work/behavior-*) its
models with the named config and writes bench/results/behavior_<part>[-TAG].json.

    python bench/bench_behavior.py synthetic [--methods ours,gaussian,...] [--set KEY=VALUE ...] [--tag T]
    python bench/bench_behavior.py eth-ucy [--scenes eth,hotel,univ,zara1,zara2] [--set ...]
    python bench/bench_behavior.py eth-ucy-val [--scenes eth] [--holdout hotel]  # settings chosen on training files
    python bench/bench_behavior.py dog [--methods ours,gaussian,one_stage] [--set ...]
    python bench/bench_behavior.py speed [--checkpoint DIR]   # default: the synthetic table's ours model
    python bench/bench_behavior.py oracle [--trials 3]   # the synthetic table's bound: the simulator itself
    python bench/bench_behavior.py goal [--extra-worlds N] [--places] [--set ...]  # the goal stage trained alone
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.chdir(ROOT)
from a2s_behavior import datasets
from a2s_behavior.adapters import synthetic
from a2s_behavior.adapters.eth_ucy import SCENES
from a2s_behavior.cli import fit, keyed_test_windows, table, test_windows, usable_motions, windows_of
from a2s_behavior.config import BehaviorConfig, variant
from a2s_behavior.encode import heading_in, to_frame
from a2s_behavior.evaluate import (
    evaluate,
    evaluate_row,
    evaluated_windows,
    final_error,
    goal_error,
    orientation_error,
    path_error,
)
from a2s_behavior.model import BehaviorModel, window_stats
from a2s_behavior.nets import GoalDenoiser
from a2s_behavior.train import Batches, load, optimizer, training_hash
from a2s_slam.config import load_config
from a2s_slam.log import setup_logging

RESULTS = ROOT / "bench" / "results"
WORK = ROOT / "bench" / "work"
# Published ETH/UCY best-of-20 ADE/FDE (m), averaged over the five scenes, as tabulated in the LED
# paper (Mao et al., CVPR 2023, Table 1) and, for MoFlow, its own paper (Fu et al., CVPR 2025).
PUBLISHED = {"Social-GAN": (0.61, 1.21), "Trajectron++": (0.30, 0.51), "MID": (0.21, 0.38), "LED": (0.21, 0.33),
             "MoFlow": (0.20, 0.32)}


def machine() -> dict:
    return {"cpu": platform.processor() or platform.machine(), "threads": torch.get_num_threads(),
            "torch": torch.__version__, "date": time.strftime("%Y-%m-%d %H:%M")}


def model_dir(work: Path, name: str, cfg: BehaviorConfig) -> Path:
    """Where ``name``'s model of ``cfg`` is kept: keyed by the training hash, so a variant of only how
    it samples reuses the model, and a `--set` of a training key trains beside it, not over it."""
    return work / f"{name}-{training_hash(cfg)}"


def run_table(cfg: BehaviorConfig, methods: list[str], work: Path, control: bool = True) -> dict:
    train, test = datasets.load_split(cfg.data)
    rows = {}
    for name in methods:
        c = variant(cfg, name)
        t0 = time.time()
        model = fit(c, model_dir(work, name, c), train)
        t_train = time.time() - t0
        w = test_windows(c, test)
        b = Batches(w, c.spec(), c.model.use_scene)
        t0 = time.time()
        row = evaluate_row(model, c, w, b, control)
        row["train_s"], row["eval_s"] = t_train, time.time() - t0
        row["train_windows"] = int(sum(max(0, (len(m) - c.data.past - c.data.future) // c.data.stride + 1)
                                       for m in train if len(m) >= c.data.past + c.data.future))
        rows[name] = row
        print(f"{name}: train {t_train:.0f} s, " + ", ".join(f"{k} {row['free'][k]['mean']:.3f}"
                                                            for k in ("goal", "path", "orientation", "body")),
              flush=True)
    return rows


def table_part(args, cfg):
    """The evaluation table (synthetic world; dog: body given path against Gaussian and 1-stage)."""
    rows = run_table(cfg, args.methods.split(","), WORK / f"behavior-{args.part}", control=not args.no_control)
    print(table(rows))
    return {"config": cfg.model_dump(mode="json"), "methods": rows}


def eth_ucy(args, cfg):
    out = {"config": cfg.model_dump(mode="json"), "scenes": {}, "published_average": PUBLISHED}
    for scene in args.scenes.split(","):
        c = cfg.model_copy(deep=True)
        c.data.scene = scene
        scale = args.eth_test_scale if scene == "eth" else 1.0  # MID's: eth's test file shrunk, errors divided back
        train, test = datasets.eth_ucy_split(c.data, scale)
        t0 = time.time()
        model = fit(c, model_dir(WORK / "behavior-eth-ucy", scene, c), train)
        t_train = time.time() - t0
        # every window (as Trajectron++, MID and AgentFormer cut them), scored on Social-GAN's subset too
        c.eval.test_windows = "every"
        w, keys = keyed_test_windows(c, test)
        sgan = datasets.eth_ucy_test_keys(c.data, "social-gan")
        r = evaluate(model, w, Batches(w, c.data.spec(), False), c.eval.k, c.eval.trials, sampler=c.eval.sampler,
                     subsets={"social-gan": np.array([k in sgan for k in keys])})
        (ade, ade_std), (fde, fde_std) = ((r[m]["mean"] / scale, r[m]["std"] / scale) for m in ("path", "final"))
        g = {m: r[f"social-gan/{m}"]["mean"] / scale for m in ("path", "final")}
        out["scenes"][scene] = {"windows": len(w), "ade": ade, "ade_std": ade_std, "fde": fde, "fde_std": fde_std,
                                "social_gan": {"windows": r["subset_windows"]["social-gan"], "ade": g["path"],
                                               "fde": g["final"]},
                                "train_s": t_train, "test_scale": scale}
        print(f"{scene}: {len(w)} windows, ADE {ade:.3f} FDE {fde:.3f}; Social-GAN's "
              f"{r['subset_windows']['social-gan']}: ADE {g['path']:.3f} FDE {g['final']:.3f} "
              f"(train {t_train:.0f} s)", flush=True)
        result_path(args).write_text(json.dumps({**out, "partial": True, "command": " ".join(sys.argv)}, indent=1))
    sc = out["scenes"].values()
    out["average"] = {"ade": float(np.mean([s["ade"] for s in sc])), "fde": float(np.mean([s["fde"] for s in sc])),
                      "social_gan": {m: float(np.mean([s["social_gan"][m] for s in sc])) for m in ("ade", "fde")}}
    print(f"average: ADE {out['average']['ade']:.3f} FDE {out['average']['fde']:.3f}; Social-GAN's windows: ADE "
          f"{out['average']['social_gan']['ade']:.3f} FDE {out['average']['social_gan']['fde']:.3f}")
    return out


def eth_ucy_val(args, cfg):
    """The sampling settings (guidance scale, x0 bound, goal pool) chosen without the test scenes: one fold's
    model (``--scenes``, default eth) trained on the first 80 % of each of its training files (by a
    pedestrian's first timestamp) and evaluated on 1,000 evenly spaced 8 + 12 windows of the last 20 %;
    with ``--holdout SCENE``, trained without that scene's files and evaluated on 1,000 of their windows
    (a new place, as the leave-one-out protocol tests)."""
    scene = args.scenes.split(",")[0]
    c = cfg.model_copy(deep=True)
    c.data.scene = scene
    motions, _ = datasets.load_split(c.data)
    train, val = [], []
    if args.holdout:  # across scenes, as the protocol tests: another scene's files held out whole
        if args.holdout == scene or args.holdout not in SCENES:
            raise SystemExit(f"--holdout: one of the fold's training scenes "
                             f"({', '.join(sorted(set(SCENES) - {scene}))})")
        for m in motions:
            (val if Path(m.source).stem in SCENES[args.holdout] else train).append(m)
    else:  # within each file: its last 20 % of pedestrians
        for source in sorted({m.source for m in motions}):
            mine = [m for m in motions if m.source == source]
            cut = np.quantile([m.timestamps[0] for m in mine], 0.8)
            for m in mine:
                (train if m.timestamps[0] < cut else val).append(m)
    name = f"val-{scene}" + (f"-without-{args.holdout}" if args.holdout else "")
    model = fit(c, model_dir(WORK / "behavior-eth-ucy", name, c), train)
    w = windows_of(c, usable_motions(c, val), stride=1)
    w = w.take(evaluated_windows(len(w), 1000))  # evenly spaced, to keep the grid minutes
    batches = Batches(w, c.data.spec(), False)
    out = {"config": c.model_dump(mode="json"), "fold": scene, "holdout": args.holdout, "train_tracks": len(train),
           "val_tracks": len(val),
           "windows": len(w), "grid": []}
    grid = itertools.product((float(g) for g in args.guidance.split(",")),
                             (None if x == "none" else float(x) for x in args.clip.split(",")),
                             (int(n) for n in args.goal_pool.split(",")))
    for guidance, clip, pool in grid:
        model.cfg.diffusion.clip_x0, model.cfg.diffusion.goal_pool = clip, pool
        t = time.time()
        r = evaluate(model, w, batches, c.eval.k, c.eval.trials, sampler=c.eval.sampler, guidance=guidance)
        if model.hypotheses:  # the head's goals: no pool, no guidance of the goal
            pool = None
        row = {"guidance": guidance, "clip_x0": clip, "goal_pool": pool, "ade": r["path"]["mean"],
               "fde": r["final"]["mean"], "eval_s": time.time() - t}
        out["grid"].append(row)
        print(f"guidance {guidance} clip_x0 {clip} goal_pool {pool}: ADE {row['ade']:.3f} FDE {row['fde']:.3f} "
              f"({row['eval_s']:.0f} s)", flush=True)
    return out


def speed(args, cfg):
    """ms to sample K = 16 goals + paths + bodies (5.6 s at 10 fps) for one window."""
    checkpoint = args.checkpoint or model_dir(WORK / "behavior-synthetic", "ours", variant(cfg, "ours"))
    model = load(checkpoint)
    c = model.cfg
    _, test = datasets.load_split(c.data)
    w = test_windows(c, test[:1])
    b = Batches(w, c.data.spec(), c.model.use_scene)(np.arange(1))
    out = {"checkpoint": str(checkpoint), "k": 16, "repeats": args.repeats}
    for name, opts in (("ddpm_50", {"sampler": "ddpm"}), ("ddim_10", {"sampler": "ddim", "ddim_steps": 10}),
                       ("ddim_5", {"sampler": "ddim", "ddim_steps": 5})):
        model.sample(b, 16, torch.Generator().manual_seed(0), **opts)  # warm up
        times = []
        for r in range(args.repeats):
            t0 = time.perf_counter()
            model.sample(b, 16, torch.Generator().manual_seed(r), **opts)
            times.append(1000 * (time.perf_counter() - t0))
        out[name] = {"median_ms": float(np.median(times)), "min_ms": float(np.min(times))}
        print(f"{name}: median {np.median(times):.0f} ms (min {np.min(times):.0f})", flush=True)
    return out


def oracle(args, cfg):
    """The synthetic table's windows predicted by the simulator itself: its full state (hidden timers
    and plans included) rolled forward K times with fresh randomness; no learned model can do better
    on average. Goal, path and orientation minADE (the body is not rolled out)."""
    d, e = cfg.data, cfg.eval
    _, test = datasets.load_split(cfg.data)
    w = test_windows(cfg, test)
    idx = evaluated_windows(len(w), e.max_windows)
    first = d.videos - d.test_videos  # index of the first test video among the world's agent videos
    keys = [(first + int(w.motion[i]), int(w.frame[i])) for i in idx]
    starts = {}
    for video, t in keys:
        starts.setdefault(video, []).append(t)
    per_trial = {m: [] for m in ("goal", "path", "orientation", "final")}
    t0 = time.time()
    for trial in range(args.trials):
        rolls = synthetic.oracle_futures(starts, e.k, d.future, d.videos, d.frames, seed=d.world_seed,
                                         days=d.days, fps=d.fps, rollout_seed=trial)
        world = np.stack([rolls[key] for key in keys])  # (N, K, F, 3): x, y, yaw
        N, K, F = world.shape[:3]
        xyz = np.concatenate([world[..., :2], np.zeros((N, K, F, 1))], -1)
        T = w.T_world_ego[idx]
        ego = to_frame(T, xyz.reshape(N, -1, 3)).reshape(xyz.shape)
        path = np.concatenate([ego, heading_in(T, world[..., 2].reshape(N, -1)).reshape(N, K, F, 2)], -1)
        truth = w.path[idx]
        per_trial["goal"].append(goal_error(path[:, :, -1, :3], w.goal[idx]).mean())
        per_trial["path"].append(path_error(path, truth).mean())
        per_trial["final"].append(final_error(path, truth).mean())
        per_trial["orientation"].append(orientation_error(path, truth).mean())
        print(f"trial {trial}: " + ", ".join(f"{m} {v[-1]:.3f}" for m, v in per_trial.items()), flush=True)
    return {"config": cfg.model_dump(mode="json"), "seconds": time.time() - t0, "oracle": {
        m: {"mean": float(np.mean(v)), "std": float(np.std(v))} for m, v in per_trial.items()} | {
        "windows": len(idx), "k": e.k, "trials": args.trials}}


def goal_only(args, cfg):
    """The hierarchical model's goal stage (the codes and the goal denoiser) trained alone with
    ``cfg.train``'s steps, batch and learning rate, on the synthetic table's training videos plus
    ``--extra-worlds`` x 32 videos of other world seeds (2, 3, ...: other furniture moves, other
    randomness); goal minADE (the model's goal sampler, DDPM by default; K samples) on the table's test
    windows, ``--trials`` trials, and on 200 random training windows (under-fitting vs not generalising).
    With ``--places`` the denoiser also reads where the day's four places are, in the ego frame (an oracle
    input: the motion does not say)."""
    if cfg.model.method != "hierarchical":
        raise SystemExit(f"goal: model.method must be hierarchical (got {cfg.model.method!r})")
    if cfg.model.goal_stage != "diffusion":
        raise SystemExit("goal: trains the goal denoiser alone; leave model.goal_stage at diffusion")
    d, e, diff = cfg.data, cfg.eval, cfg.diffusion
    if args.places and args.extra_worlds:
        raise SystemExit("goal: --places reads the table's world only; leave out --extra-worlds")
    train, test = datasets.load_split(d)
    for seed in range(2, 2 + args.extra_worlds):
        train += synthetic.simulate_world(40, d.frames, seed=seed, days=10, fps=d.fps)[:32]
    w, wt = windows_of(cfg, train), test_windows(cfg, test)
    spec = cfg.spec()
    bt, bte = Batches(w, spec, cfg.model.use_scene), Batches(wt, spec, cfg.model.use_scene)
    torch.manual_seed(cfg.train.seed)
    model = BehaviorModel(cfg, window_stats(w, cfg, bt.channels))
    if args.places:  # an oracle input: the goal denoiser also reads where the day's four places are
        places = synthetic.world_places(d.videos, d.frames, seed=d.world_seed, days=d.days, fps=d.fps)
        model.goal_net = GoalDenoiser(3, model.codes.dim + 8, hidden=cfg.model.goal_hidden)
    extra = {"train": places_in_ego(w, places), "test": places_in_ego(wt, places[d.videos - d.test_videos:])} \
        if args.places else {}
    opt, sched = optimizer(model.parameters(), cfg)  # only the goal stage's encoders and denoiser get gradients

    def goal_condition(b, part: str, idx, repeat: int = 1):
        """ω for the goal stage of windows ``idx`` of ``part`` (train or test), with ``--places`` the places."""
        c = model.conditions(b, repeat)("goal")
        if part not in extra:
            return c
        return torch.cat([c, extra[part][torch.as_tensor(idx)].repeat_interleave(repeat, 0)], 1)
    rng = np.random.default_rng(cfg.train.seed)
    t0 = time.time()
    model.train()
    for step in range(cfg.train.steps):
        idx = rng.choice(len(w), cfg.train.batch)
        b = model.prepare(bt(idx))
        loss = model.diffusion.loss(model.goal_net, b["goal"], drop_prob=diff.cond_drop,
                                    cond=goal_condition(b, "train", idx))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        if step % 500 == 0:
            print(f"step {step}: loss {loss.item():.3f}, {time.time() - t0:.0f} s", flush=True)
    train_s = time.time() - t0
    model.eval()

    def minade(batches, windows, idx, seed, part):
        """The goal as ``model.sample`` draws it (the goal sampler), without the path and body."""
        with torch.no_grad():
            b = model.prepare(batches(idx))
            n = model.diffusion.sample(model.goal_net, (len(idx) * e.k, 3), cond=goal_condition(b, part, idx, e.k),
                                       method=diff.goal_sampler, guidance=diff.guidance, ddim_steps=diff.ddim_steps,
                                       clip=diff.clip_x0, generator=torch.Generator().manual_seed(seed))
            goal = model.norm["goal"].inverse(n).view(len(idx), e.k, 3).numpy()
        return float(goal_error(goal, windows.goal[idx]).mean())
    idx = evaluated_windows(len(wt), e.max_windows)
    test_runs = [minade(bte, wt, idx, 1000 * trial, "test") for trial in range(args.trials)]
    on_train = minade(bt, w, np.random.default_rng(5).choice(len(w), 200, replace=False), 7, "train")
    print(f"goal minADE {np.mean(test_runs):.3f} ± {np.std(test_runs):.3f} m on test windows, {on_train:.3f} m on "
          f"training windows; {len(w)} training windows, trained in {train_s:.0f} s", flush=True)
    return {"config": cfg.model_dump(mode="json"), "extra_worlds": args.extra_worlds, "places": args.places,
            "train_windows": len(w),
            "train_s": train_s, "goal": {"mean": float(np.mean(test_runs)), "std": float(np.std(test_runs)),
                                         "trials": test_runs, "windows": len(idx), "k": e.k},
            "goal_on_training_windows": on_train}


def places_in_ego(w, places: list) -> torch.Tensor:
    """(N, 8) each window's day's four places (x, y per place, PLACES order) in its ego frame, / 2 m;
    ``places[i]``: the (4, 2) places of the video of motion i."""
    P = np.stack([places[int(m)] for m in w.motion])
    P = np.concatenate([P, np.zeros((*P.shape[:2], 1))], -1)
    ego = to_frame(w.T_world_ego, P)[..., :2]
    return torch.as_tensor(ego.reshape(len(w), -1) / 2.0, dtype=torch.float32)


def _tag(args) -> str:
    return f"-{args.tag}" if args.tag else ""


def result_path(args) -> Path:
    """bench/results/behavior_<part>[-TAG].json (eth-ucy writes it after each scene too, marked partial)."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    return RESULTS / f"behavior_{args.part}{_tag(args)}.json"


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("part", choices=["synthetic", "eth-ucy", "eth-ucy-val", "dog", "speed", "oracle", "goal"])
    p.add_argument("--methods", default="ours,location_prior,gaussian,one_stage,no_observer,no_scene,world_frame")
    p.add_argument("--scenes", default="eth,hotel,univ,zara1,zara2")
    p.add_argument("--checkpoint", type=Path, help="speed: a trained model (default: the synthetic table's ours "
                   "model of this config, bench/work/behavior-synthetic/ours-<training hash>)")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--trials", type=int, default=3, help="oracle, goal: trials (oracle: each K rollouts per window)")
    p.add_argument("--extra-worlds", type=int, default=0, help="goal: add 32 videos of each of this many other worlds")
    p.add_argument("--places", action="store_true", help="goal: the denoiser also reads the day's four places "
                   "(an oracle input: the ego positions of the bowl, bed, sofa and window)")
    p.add_argument("--guidance", default="1.0,0.7,0.4", help="eth-ucy-val: guidance scales tried")
    p.add_argument("--clip", default="5,none", help="eth-ucy-val: x0 bounds tried (none: unbounded)")
    p.add_argument("--goal-pool", default="0", help="eth-ucy-val: goal pools tried (diffusion.goal_pool; 0: off)")
    p.add_argument("--holdout", default="", help="eth-ucy-val: validate on this other scene's files, held out "
                   "of training whole (default: the last 20 %% of each training file)")
    p.add_argument("--no-control", action="store_true", help="synthetic, dog: the free table only (no path given "
                   "the goal, no body given the path)")
    p.add_argument("--eth-test-scale", type=float, default=1.0, help="eth-ucy: eth's test coordinates multiplied "
                   "by this before predicting, the errors divided back (MID's convention: 0.6; 1: the standard)")
    p.add_argument("--set", action="append", default=[], dest="overrides")
    p.add_argument("--tag", default="")
    p.add_argument("--threads", type=int, default=2, help="torch threads (1 runs small models as fast, and two "
                   "benchmarks side by side without oversubscribing 2 cores)")
    args = p.parse_args()
    setup_logging()
    torch.set_num_threads(args.threads)
    config = {"synthetic": "behavior.yaml", "eth-ucy": "behavior-eth-ucy.yaml", "eth-ucy-val": "behavior-eth-ucy.yaml",
              "dog": "behavior-dog.yaml", "speed": "behavior.yaml", "oracle": "behavior.yaml",
              "goal": "behavior.yaml"}[args.part]
    cfg = load_config(BehaviorConfig, ROOT / "configs" / config, args.overrides)
    if args.part == "dog" and args.methods == p.get_default("methods"):
        args.methods = "ours,gaussian,one_stage"
    t0 = time.time()
    result = {"synthetic": table_part, "eth-ucy": eth_ucy, "eth-ucy-val": eth_ucy_val, "dog": table_part,
              "speed": speed, "oracle": oracle, "goal": goal_only}[args.part](args, cfg)
    result.update(machine=machine(), wall_s=time.time() - t0, command=" ".join(sys.argv))
    path = result_path(args)
    path.write_text(json.dumps(result, indent=1))
    print(f"-> {path}")


if __name__ == "__main__":
    main()
