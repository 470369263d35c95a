"""How close each ICP refinement brings the verified loops of a registered workspace to the reference.

The loops that the workspace's last registration verified (its ``report.json``) are verified again up to
the coarse ICP (XFeat matches, PnP, point-to-plane ICP at ``loops.icp_voxel``, the same gates), and that
one coarse pose of each loop is refined by every variant in turn (``method@voxel,voxel,...``: Open3D's
point-to-plane or generalized ICP, coarse to fine, correspondences within twice the voxel, as
``a2s_slam.pointcloud.refine_icp`` does in the pipeline). Each refined relative pose is compared with
the reference's (the captures' own poses, or ``--reference DIR`` as for ``a2s-evaluate``; its rotations
projected onto SO(3) by ``a2s_slam.evaluate.reference_poses``). No pose graph is solved: this isolates the loop edges.
Loops verified only from a localizer seed are left out (they need the seed of that session).

    python bench/bench_loop_refinement.py --workspace bench/work/register-7scenes/ws --tag 7scenes
    python bench/bench_loop_refinement.py --workspace demo-output/workspace --reference demo-output/captures --tag demo
    # -> bench/results/loop_refinement[-<tag>].json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from a2s_slam.capture.workspace import Workspace  # noqa: E402
from a2s_slam.config import load_config  # noqa: E402
from a2s_slam.evaluate import reference_poses  # noqa: E402
from a2s_slam.geometry import pose_difference  # noqa: E402
from a2s_slam.log import progress, setup_logging  # noqa: E402
from a2s_slam.loops import verify  # noqa: E402
from a2s_slam.pipeline import RegisterConfig, cached_keyframes, cached_odometry  # noqa: E402
from a2s_slam.pointcloud import ICP_METHODS, refine_icp  # noqa: E402

VARIANTS = ["point_to_plane@0.02,0.01", "generalized@0.015", "generalized@0.02,0.01", "generalized@0.02",
            "point_to_plane@0.015"]


def parse_variant(text: str) -> tuple[str, list[float]]:
    method, _, voxels = text.partition("@")
    if method not in ICP_METHODS or not voxels:
        raise SystemExit(f"--variants: '{text}' is not METHOD@VOXEL[,VOXEL...] with METHOD one of {list(ICP_METHODS)}")
    return method, [float(v) for v in voxels.split(",")]


def keyframes_and_references(ws: Workspace, config: RegisterConfig, folder: Path | None):
    """{(video, frame index): Keyframe} over every video's keyframes, and {video: (N, 4, 4) reference}."""
    keyframes, refs = {}, {}
    for number, name in enumerate(ws.videos()):
        video = ws.video(name)
        for kf in cached_keyframes(ws, video, cached_odometry(ws, video, config.odometry), number, config):
            keyframes[(name, kf.index)] = kf
        refs[name] = reference_poses(ws, name, folder)
    return keyframes, refs


def error(T_ref: np.ndarray, T: np.ndarray) -> tuple[float, float]:
    """(cm, deg) between two relative poses."""
    metres, degrees = pose_difference(T_ref, T)
    return 100 * metres, degrees


def summary(errors: np.ndarray) -> dict:
    cm, deg = errors[:, 0], errors[:, 1]
    return {"loops": len(errors), "cm_median": float(np.median(cm)), "cm_p75": float(np.percentile(cm, 75)),
            "cm_p90": float(np.percentile(cm, 90)), "cm_rms": float(np.sqrt(np.mean(cm**2))),
            "deg_median": float(np.median(deg)), "deg_p90": float(np.percentile(deg, 90)),
            "deg_rms": float(np.sqrt(np.mean(deg**2)))}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workspace", type=Path, required=True, help="a workspace registered by a2s-register")
    p.add_argument("--reference", type=Path, default=None, help="reference folder (default: the captures' poses)")
    p.add_argument("--variants", default=";".join(VARIANTS), help="METHOD@VOXELS, separated by ';'")
    p.add_argument("--set", action="append", default=[], dest="overrides", help="register config override")
    p.add_argument("--tag", default="")
    args = p.parse_args()
    setup_logging()
    variants = [parse_variant(v) for v in args.variants.split(";")]
    ws = Workspace(args.workspace)
    config = load_config(RegisterConfig, None, args.overrides)
    coarse_config = config.loops.model_copy(update={"icp_refine_voxels": []})
    keyframes, refs = keyframes_and_references(ws, config, args.reference)
    report = json.loads((ws.path / "registration" / "report.json").read_text())
    loops = [(tuple(lp["a"]), tuple(lp["b"]), lp["accepted"]) for lp in report["loops"]]

    t = time.perf_counter()
    coarse, skipped = [], {"no reference": 0, "coarse verification failed": 0}
    with progress() as bar:
        task = bar.add_task("coarse ICP of the verified loops", total=len(loops))
        for a, b, accepted in loops:
            bar.advance(task)
            Ra, Rb = refs[a[0]][a[1]], refs[b[0]][b[1]]
            if not (np.isfinite(Ra).all() and np.isfinite(Rb).all()):
                skipped["no reference"] += 1
                continue
            v = verify(keyframes[a], keyframes[b], coarse_config)
            if not v.ok:  # verified from a localizer seed, or under other settings than these
                skipped["coarse verification failed"] += 1
                continue
            coarse.append((a, b, accepted, v.T_ab, np.linalg.inv(Ra) @ Rb))
    coarse_seconds = time.perf_counter() - t
    t = time.perf_counter()  # every keyframe's clouds at every voxel first, so that no variant's time has them
    for voxel in sorted({v for _, voxels in variants for v in voxels}):
        for a, b, *_ in coarse:
            keyframes[a].icp_cloud(voxel), keyframes[b].icp_cloud(voxel)
    cloud_seconds = time.perf_counter() - t
    accepted = np.array([c[2] for c in coarse])
    seconds = {"coarse": coarse_seconds}
    per_loop = {"coarse": np.array([error(T_ref, T) for *_, T, T_ref in coarse])}
    for method, voxels in variants:
        name = f"{method}@{','.join(f'{v:g}' for v in voxels)}"
        t = time.perf_counter()
        out = []
        for a, b, _, T, T_ref in coarse:
            ka, kb = keyframes[a], keyframes[b]
            T = refine_icp([ka.icp_cloud(v) for v in voxels], [kb.icp_cloud(v) for v in voxels], T, voxels, method,
                           config.loops.icp_iterations, config.loops.icp_refine_tolerance)
            out.append(error(T_ref, T))
        per_loop[name] = np.array(out)
        seconds[name] = time.perf_counter() - t
    first = list(per_loop.values())[1]  # the first variant's errors (there is at least one variant)
    rows = {}
    for name, e in per_loop.items():
        row = rows[name] = {"seconds": seconds[name], "all": summary(e), "accepted": summary(e[accepted])}
        if name != "coarse":
            row["closer_than_first_variant"] = float(np.mean(e[:, 0] < first[:, 0]))
        print(f"{name:28s} all {row['all']['cm_median']:.2f} / {row['all']['cm_p90']:.2f} cm (median / p90), "
              f"{row['all']['deg_median']:.3f} / {row['all']['deg_p90']:.3f} deg; accepted "
              f"{row['accepted']['cm_median']:.2f} / {row['accepted']['cm_p90']:.2f} cm, "
              f"{row['accepted']['deg_median']:.3f} / {row['accepted']['deg_p90']:.3f} deg ({row['seconds']:.0f} s)",
              flush=True)
    out = {"workspace": str(args.workspace), "reference": str(args.reference) if args.reference else "captures",
           "overrides": args.overrides, "loops_in_report": len(loops), "loops_compared": len(coarse),
           "accepted_compared": int(accepted.sum()), "skipped": skipped, "clouds_seconds": cloud_seconds,
           "variants": rows}
    path = ROOT / "bench" / "results" / f"loop_refinement{'-' + args.tag if args.tag else ''}.json"
    path.write_text(json.dumps(out, indent=1))
    print("wrote", path)


if __name__ == "__main__":
    main()
