"""minADE over K samples (goal m, path m, orientation rad, body rad or m), mean ± std over L trials,
as the reference reports them; best-of-K ADE/FDE for 2-D trajectory benchmarks."""

from __future__ import annotations

import numpy as np
import torch

from a2s_behavior.baselines import LocationPrior
from a2s_behavior.encode import Windows
from a2s_slam.log import progress

METRICS = ("goal", "path", "orientation", "body")


def goal_error(goal_k: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """(N,) min over K of the goal's distance (m). goal_k (N, K, 3), goal (N, 3)."""
    return np.linalg.norm(goal_k - goal[:, None], axis=-1).min(1)


def path_error(path_k: np.ndarray, path: np.ndarray) -> np.ndarray:
    """(N,) min over K of the mean distance over the future (m): minADE. path_k (N, K, T, ≥3)."""
    return np.linalg.norm(path_k[..., :3] - path[:, None, :, :3], axis=-1).mean(-1).min(1)


def final_error(path_k: np.ndarray, path: np.ndarray) -> np.ndarray:
    """(N,) min over K of the distance at the last step (m): minFDE."""
    return np.linalg.norm(path_k[..., -1, :3] - path[:, None, -1, :3], axis=-1).min(1)


def orientation_error(path_k: np.ndarray, path: np.ndarray) -> np.ndarray:
    """(N,) min over K of the mean absolute heading difference (rad); channels 3, 4 are cos, sin."""
    a = np.arctan2(path_k[..., 4], path_k[..., 3])
    b = np.arctan2(path[:, None, :, 4], path[:, None, :, 3])
    return np.abs(np.angle(np.exp(1j * (a - b)))).mean(-1).min(1)


def rotations_from_6d(x: np.ndarray) -> np.ndarray:
    """(..., 6) two columns -> (..., 3, 3) by Gram-Schmidt."""
    a, b = x[..., :3], x[..., 3:6]
    c1 = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-9)
    b = b - (c1 * b).sum(-1, keepdims=True) * c1
    c2 = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-9)
    return np.stack([c1, c2, np.cross(c1, c2)], -1)


def body_error(body_k: np.ndarray, body: np.ndarray, kind: str) -> np.ndarray:
    """(N,) min over K of the mean body error over frames and parts: bones (9 per bone: 6-D rotation,
    translation) as the geodesic angle of each bone's rotation in its root frame (rad); joints (3 per
    joint) as the joint position distance (m)."""
    if kind == "bones":
        n, k, t, d = body_k.shape
        Rk = rotations_from_6d(body_k.reshape(n, k, t, d // 9, 9)[..., :6])
        R = rotations_from_6d(body.reshape(n, 1, t, d // 9, 9)[..., :6])
        cos = (np.einsum("...ij,...ij->...", Rk, R) - 1) / 2
        return np.arccos(np.clip(cos, -1, 1)).mean((-1, -2)).min(1)
    if kind == "joints":
        n, k, t, d = body_k.shape
        diff = (body_k - body[:, None]).reshape(n, k, t, d // 3, 3)
        return np.linalg.norm(diff, axis=-1).mean((-1, -2)).min(1)
    return np.full(len(body), np.nan)


def sample_method(method, w: Windows, idx: np.ndarray, batches, k: int, generator: torch.Generator,
                  control: str | None = None, batch: int = 64, advance=None, **opts) -> dict:
    """Samples of ``method`` (a BehaviorModel or a LocationPrior) for windows ``idx``, numpy.
    ``control``: None, "goal" (the true goal is given) or "path" (the true path is given);
    ``advance(n)``, if given, is called after every n windows (progress)."""
    out = {"goal": [], "path": [], "body": []}
    for chunk in np.array_split(idx, max(1, int(np.ceil(len(idx) / batch)))):
        b = batches(chunk)
        fix = {"goal": b["goal"]} if control == "goal" else {"path": b["path"]} if control == "path" else {}
        if isinstance(method, LocationPrior):
            s = method.sample(w, chunk, k, w.path.shape[1], generator, **fix)
        else:
            s = method.sample(b, k, generator, **fix, **opts)
        for key, parts in out.items():
            parts.append(s[key].numpy())
        if advance is not None:
            advance(len(chunk))
    return {key: np.concatenate(v) for key, v in out.items()}


def evaluated_windows(n: int, max_windows: int | None) -> np.ndarray:
    """The windows a table evaluates: all ``n``, or ``max_windows`` of them evenly spaced."""
    idx = np.arange(n)
    if max_windows is not None and n > max_windows:
        idx = idx[np.linspace(0, n - 1, max_windows).round().astype(int)]
    return idx


def evaluate(method, w: Windows, batches, k: int = 16, trials: int = 12, max_windows: int | None = None,
             control: str | None = None, seed: int = 0, subsets: dict[str, np.ndarray] | None = None,
             **opts) -> dict:
    """minADE of each metric (and minFDE as "final"): per trial the mean over windows; returned as mean
    and std over trials. ``subsets``: name -> boolean mask over ``w``'s windows; path and final errors
    are also returned over the evaluated windows of each (the same samples)."""
    idx = evaluated_windows(len(w), max_windows)
    subsets = {name: np.asarray(mask, bool)[idx] for name, mask in (subsets or {}).items()}
    per_trial = {m: [] for m in (*METRICS, "final", *(f"{n}/{m}" for n in subsets for m in ("path", "final")))}
    with progress() as bar:
        task = bar.add_task(f"sampling {k} behaviours of {len(idx)} windows" + (f" ({control} given)" if control
                                                                                 else ""), total=trials * len(idx))
        for trial in range(trials):
            gen = torch.Generator().manual_seed(seed + 1000 * trial)
            s = sample_method(method, w, idx, batches, k, gen, control, advance=lambda n: bar.advance(task, n),
                              **opts)
            truth_path, truth_body = w.path[idx], w.body[idx]
            per_trial["goal"].append(goal_error(s["goal"], w.goal[idx]).mean())
            pe, fe = path_error(s["path"], truth_path), final_error(s["path"], truth_path)
            per_trial["path"].append(pe.mean())
            per_trial["final"].append(fe.mean())
            for name, mask in subsets.items():
                per_trial[f"{name}/path"].append(pe[mask].mean())
                per_trial[f"{name}/final"].append(fe[mask].mean())
            per_trial["orientation"].append(orientation_error(s["path"], truth_path).mean())
            per_trial["body"].append(body_error(s["body"], truth_body, w.body_kind).mean())
    return {m: {"mean": float(np.mean(v)), "std": float(np.std(v))} for m, v in per_trial.items()} | {
        "windows": len(idx), "k": k, "trials": trials, "control": control,
        "subset_windows": {name: int(mask.sum()) for name, mask in subsets.items()}}


def evaluate_row(model, cfg, w: Windows, batches, control: bool = True) -> dict:
    """One row of the table: free sampling, and (unless 1-stage) the control table's path given the
    true goal and body given the true path (a path head has no path given a goal: only the body's);
    diffusion models sample with ``cfg.eval.sampler``."""
    e = cfg.eval
    opts = {"sampler": e.sampler} if cfg.model.method in ("hierarchical", "one_stage") else {}
    row = {"free": evaluate(model, w, batches, e.k, e.trials, e.max_windows, **opts)}
    if control and cfg.model.method != "one_stage":
        given_goal = [] if getattr(model, "path_head", False) else [("path_given_goal", "goal")]
        for name, given in given_goal + [("body_given_path", "path")]:
            row[name] = evaluate(model, w, batches, e.k, e.trials, e.max_windows, control=given, **opts)
    return row
