"""Synthetic-world benchmark: render speed at the tiny and demo resolutions, each beside baselines
measured in the same run, and the wall time and peak memory of generating the month preset.

    python bench/bench_synth.py                 # render speeds, then the month preset (long)
    python bench/bench_synth.py --skip-month    # render speeds only
    python bench/bench_synth.py --only-month    # the month preset only (merged into the JSON)

Writes bench/results/synth.json. Baselines: 'write only' (JPEG + lzfse encoding and writing of the
same frames, no rendering) and a plain reference renderer casting one ray per Python loop.
"""

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from a2s_slam.synth import agent, generate, home, render, sensor
from a2s_slam.synth.presets import get_preset
from a2s_slam.synth.record3d_writer import Record3DWriter

RESULTS = Path(__file__).parent / "results" / "synth.json"


def _frames_to_render(preset, n):
    """n frames of an agent video (simulated, not yet rendered) and what rendering them needs."""
    body = agent.make_body(preset.agent)
    layout = home.base_layout()
    scene = generate.Scene.build(layout, body)
    v = generate.VideoPlan("bench", 1, False, n, 1)
    track = generate.simulate(v, scene, body, preset.fps, generate.rng_for(0, 2, 1))
    K, _ = generate.intrinsics(preset)
    prims = [scene.prims + agent.body_primitives(body, track["T_world_bones"][i]) for i in range(n)]
    return prims, track["T_world_cam"], K, home.sample_lighting(np.random.default_rng(0))


def bench_render(preset_name: str, n: int, reference_frames: int) -> dict:
    preset = get_preset(preset_name)
    prims, poses, K, light = _frames_to_render(preset, n)
    w, h = preset.width, preset.height
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    outs = []
    for i in range(n):
        r = render.render(prims[i], K, w, h, poses[i], light)
        outs.append((sensor.sensor_rgb(r.rgb, rng), *sensor.phone_depth(r.depth, r.cos_incidence, rng)))
    t_render = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:  # baseline 1: only encode and write the same frames
        writer = Record3DWriter(Path(tmp), K, (w, h), (w, h), 10.0, preset.jpeg_quality)
        t0 = time.perf_counter()
        for i, (rgb, depth, conf) in enumerate(outs):
            writer.add(rgb, depth, conf, poses[i])
        writer.close()
        t_write = time.perf_counter() - t0
    t0 = time.perf_counter()  # baseline 2: one ray per Python loop, same shapes and hit functions
    for i in range(reference_frames):
        _reference_depth(prims[i], K, w, h, poses[i])
    t_ref = (time.perf_counter() - t0) / reference_frames
    return {"preset": preset_name, "width": w, "height": h, "frames": n,
            "render_fps": n / t_render, "write_only_fps": n / t_write,
            "reference_per_ray_loop_fps": 1.0 / t_ref, "reference_frames": reference_frames,
            "speedup_vs_per_ray_loop": (n / t_render) * t_ref,
            "render_time_over_write_time": t_render / t_write}


def _reference_depth(prims, K, w, h, T_world_cam):
    """Depth by the simplest possible loop: each pixel's ray against each primitive, in Python."""
    Kinv, R, cam = np.linalg.inv(K), T_world_cam[:3, :3], T_world_cam[:3, 3]
    depth = np.zeros((h, w))
    for v in range(h):
        for u in range(w):
            d = R @ (Kinv @ np.array([u, v, 1.0]))
            best = np.inf
            for p in prims:
                Rp, pos = p.T_world[:3, :3], p.T_world[:3, 3]
                t = render.HIT[p.kind]((cam - pos) @ Rp, (d @ Rp)[None], p.size)[0]
                best = min(best, t)
            depth[v, u] = best
    return depth


def bench_month() -> dict:
    out = Path(tempfile.mkdtemp(prefix="synth_month_"))
    cmd = [sys.executable, "-m", "a2s_slam.synth.cli", "--preset", "month", "--out", str(out), "--quiet"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    wall = time.perf_counter() - t0
    peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # KiB on Linux
    world = json.loads((out / "world.json").read_text())
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    shutil.rmtree(out)
    frames = sum(v["frames"] for v in world["videos"])
    return {"command": "python -m a2s_slam.synth.cli --preset month --out DIR --quiet", "wall_s": wall,
            "peak_rss_mib": peak_kib / 1024, "videos": len(world["videos"]), "frames": frames,
            "frames_per_s": frames / wall, "output_gib": size / 2**30}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--skip-month", action="store_true")
    ap.add_argument("--only-month", action="store_true")
    args = ap.parse_args()
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    results["machine"] = {"cpus": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__}
    if not args.only_month:
        results["render"] = [bench_render("tiny", 120, 1), bench_render("demo", 60, 1)]
        results["render_command"] = "python bench/bench_synth.py --skip-month"
        print(json.dumps(results["render"], indent=1))
    if not args.skip_month:
        results["month"] = bench_month()
        print(json.dumps(results["month"], indent=1))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
