"""The neural localizer alone on 7-Scenes RedKitchen: trained on one run of frames, tested on another.

Training: source frames 0-598 (300 frames) with their reference poses, plus renders of their fused
scan; test: frames 600-998 (every 2nd stored frame: 100 frames), never seen in training. Reported per
model (``absolute``: pose regression, the reference's design; ``coordinates``: scene coordinates +
PnP, and the same model fitted to the test frame's depth, ``coordinates+depth``): median translation
and rotation error, the share within 0.25 m / 10° and 5 cm / 5°, the correlation of the predicted σ
with the error, training time and inference ms/frame. Beside them, in
the same run: the best constant prediction and the oracle nearest training pose (what perfect image
retrieval over the training frames would give). Published figures for context (averages over the 7
scenes, not this split): PoseNet 0.44 m / 10.4°, MapNet 0.21 m / 7.8° (RedKitchen alone: 0.23 m / 4.9°).

    python bench/bench_localizer.py [--models absolute,coordinates] [--set KEY=VALUE ...] [--tag NAME]
        [--pnp-px 4,6,8]  # also PnP from the image at these inlier thresholds (px), the same trained model
        [--split val]     # train on source frames 0-398, test on 400-598: for choosing settings
        [--rgb-focal F]   # the colour camera's focal length (default 525, as bench_register.py; 0: 585)
        # -> bench/results/localizer_7scenes[-val][-NAME].json; trained models kept in bench/work
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from a2s_slam.capture import open_capture  # noqa: E402
from a2s_slam.config import load_config  # noqa: E402
from a2s_slam.geometry import rotation_angle  # noqa: E402
from a2s_slam.localizer import Localizer, LocalizerConfig, train_localizer  # noqa: E402
from a2s_slam.log import setup_logging  # noqa: E402
from bench_register import RGB_FOCAL  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "7scenes-redkitchen"


def frames(source, indices, rgb_focal: float | None = None):
    """(rgb, T_world_cam, depth, K_rgb, K_depth) of stored frames; ``rgb_focal`` replaces the colour
    camera's focal length (the data folder ships only the depth camera's K, which the adapter then
    gives both images)."""
    out = []
    for i in indices:
        m = source.meta(i)
        K_rgb = m.K_rgb.copy()
        if rgb_focal:
            K_rgb[0, 0] = K_rgb[1, 1] = rgb_focal
        out.append((source.read_rgb(i).decode(), m.reference_pose, source.read_depth(i), K_rgb, m.K_depth))
    return out


def errors(T: np.ndarray, test) -> tuple[np.ndarray, np.ndarray]:
    t = np.array([np.linalg.norm(T[k][:3, 3] - f[1][:3, 3]) if np.isfinite(T[k]).all() else np.inf
                  for k, f in enumerate(test)])
    r = np.array([np.degrees(rotation_angle(T[k][:3, :3].T @ f[1][:3, :3])) if np.isfinite(T[k]).all() else np.inf
                  for k, f in enumerate(test)])
    return t, r


def summary(t: np.ndarray, r: np.ndarray) -> dict:
    return {"median_m": float(np.median(t)), "median_deg": float(np.median(r)),
            "within_25cm_10deg": float(np.mean((t < 0.25) & (r < 10))),
            "within_5cm_5deg": float(np.mean((t < 0.05) & (r < 5))),
            "found": float(np.isfinite(t).mean())}


def baselines(train, test) -> dict:
    P = np.stack([f[1] for f in train])
    const = np.eye(4)
    const[:3, 3] = P[:, :3, 3].mean(0)
    U, _, Vt = np.linalg.svd(P[:, :3, :3].sum(0))
    const[:3, :3] = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    nearest = []
    for f in test:  # the training pose closest to the truth (distance + angle / 30° per m)
        d = np.linalg.norm(P[:, :3, 3] - f[1][:3, 3], axis=1)
        a = np.array([np.degrees(rotation_angle(R.T @ f[1][:3, :3])) for R in P[:, :3, :3]])
        nearest.append(P[np.argmin(d + a / 30)])
    return {"constant": summary(*errors([const] * len(test), test)),
            "oracle_nearest_training_pose": summary(*errors(nearest, test))}


def trained(train, up, config: LocalizerConfig, split: str, rgb_focal: float | None = None) -> Localizer:
    """The localizer for ``config``, trained once and kept in bench/work (its training stats with it)."""
    name = (f"localizer-7scenes{'-val' if split == 'val' else ''}-{config.model}-{config.training_hash()}"
            f"{f'-rgbf{rgb_focal:g}' if rgb_focal else ''}.pt")
    path = ROOT / "bench" / "work" / name
    if path.exists():
        loc = Localizer.from_bytes(path.read_bytes())
        loc.config = config
        return loc
    loc = train_localizer(train, up, config)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(loc.to_bytes())
    return loc


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--models", default="absolute,coordinates")
    p.add_argument("--set", action="append", default=[], dest="overrides")
    p.add_argument("--tag", default="")
    p.add_argument("--split", choices=["test", "val"], default="test",
                   help="val: train on source frames 0-398, test on 400-598 "
                        "(to choose settings without the test frames)")
    p.add_argument("--pnp-px", default="", help="comma-separated PnP inlier thresholds to evaluate as well")
    p.add_argument("--rgb-focal", type=float, default=RGB_FOCAL,
                   help=f"the colour camera's focal length (px; default {RGB_FOCAL:g}, bench_register.py's; "
                        "0: the depth camera's 585, as the data ship)")
    args = p.parse_args()
    setup_logging()
    source = open_capture(DATA)
    ids = source.ids
    end, test_range = (600, "600-998, every 4th") if args.split == "test" else (400, "400-598, every 2nd")
    train = frames(source, [i for i, n in enumerate(ids) if n < end], args.rgb_focal)
    test = frames(source, [i for i, n in enumerate(ids) if n >= 600][::2] if args.split == "test" else
                  [i for i, n in enumerate(ids) if 400 <= n < 600], args.rgb_focal)
    up = -np.loadtxt(DATA / "gravity-direction.txt")
    out = {"split": {"train_frames": len(train), "train_source_frames": f"0-{end - 2}",
                     "test_frames": len(test), "test_source_frames": test_range},
           "overrides": args.overrides, "rgb_focal": args.rgb_focal,
           "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
           "baselines": baselines(train, test), "models": {}}
    for model in args.models.split(","):
        config = load_config(LocalizerConfig, None, args.overrides + [f"model={model}"])
        loc = trained(train, up, config, args.split, args.rgb_focal)
        # the coordinates model twice: from the image alone (PnP) and with the frame's depth (rigid fit)
        for name, depth in [(model, False)] + [(model + "+depth", True)] * (model == "coordinates"):
            t0 = time.perf_counter()
            pred = loc.predict([f[0] for f in test], [f[3] for f in test], *(
                ([f[2] for f in test], [f[4] for f in test]) if depth else ()))
            ms = (time.perf_counter() - t0) / len(test) * 1000
            t, r = errors(pred.T_world_cam, test)
            ok = np.isfinite(t) & (t > 0)
            out["models"][name] = summary(t, r) | {
                "sigma_error_log_correlation_m": float(np.corrcoef(np.log(pred.sigma_trans[ok]), np.log(t[ok]))[0, 1]),
                "median_sigma_m": float(np.median(pred.sigma_trans[ok])),
                "fitted_to_depth": float(pred.depth_fit.mean()),
                "inference_ms_per_frame": ms, "training": loc.stats, "config": config.model_dump()}
            print(name, json.dumps(out["models"][name] | {"training": None, "config": None}))
        for px in [float(v) for v in args.pnp_px.split(",") if v and model == "coordinates"]:
            loc.config = config.model_copy(update={"pnp_reprojection_px": px})  # inference only, not retrained
            out["models"][model]["pnp_px"] = out["models"][model].get("pnp_px", {}) | {
                str(px): summary(*errors(loc.predict([f[0] for f in test], [f[3] for f in test]).T_world_cam, test))}
            print(f"{model}, PnP at {px} px", json.dumps(out["models"][model]["pnp_px"][str(px)]))
        loc.config = config
    print("baselines", json.dumps(out["baselines"]))
    path = ROOT / "bench" / "results" / f"localizer_7scenes{'-val' if args.split == 'val' else ''}" \
        f"{'-' + args.tag if args.tag else ''}.json"
    path.write_text(json.dumps(out, indent=1))
    print("wrote", path)


if __name__ == "__main__":
    main()
