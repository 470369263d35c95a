"""Cost of the dense feature backends: XFeat against DINOv2 ViT-S/14, side by side in one process.

Times ``a2s_slam.features.dense_maps`` on a batch of random images at the localizer's size (256 x 192)
and at featuremetric's (640 x 480), XFeat and DINOv2 alternating, ``--repeats`` times each, one torch
thread (as the pipeline runs them). DINOv2's weights: ``--checkpoint`` (a real one, if you have it),
else random weights in the released ViT-S/14 layout (the cost does not depend on the values; the
JSON records which was used). Only speed and memory are measured here: accuracy needs real weights.

    python bench/bench_dense_backends.py [--checkpoint PATH]   # -> bench/results/dense_backends.json
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from a2s_slam.dinov2 import DinoV2  # noqa: E402
from a2s_slam.features import dense_maps  # noqa: E402

OUT = ROOT / "bench" / "results" / "dense_backends.json"
SIZES = {"localizer (width 256)": (192, 256), "featuremetric (width 640)": (480, 640)}


def random_vits14(path: Path) -> str:
    """ViT-S/14 in the released layout (384 wide, 12 blocks, 37 x 37 position grid), random weights."""
    torch.manual_seed(0)
    net = DinoV2(384, 12, 37)
    for name, p in net.named_parameters():
        torch.nn.init.normal_(p, std=0.02) if not name.endswith(("norm1.weight", "norm2.weight")) else \
            torch.nn.init.ones_(p)
    torch.save(net.state_dict(), path)
    return str(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", help="a real DINOv2 checkpoint (default: random ViT-S/14 weights)")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    tmp = tempfile.TemporaryDirectory()
    ckpt = args.checkpoint or random_vits14(Path(tmp.name) / "vits14-random.pth")
    rows = []
    for label, (h, w) in SIZES.items():
        x = torch.rand(args.batch, 3, h, w, generator=torch.Generator().manual_seed(0))
        times = {"xfeat": [], "dinov2": []}
        dense_maps(x[:1], "xfeat"), dense_maps(x[:1], "dinov2", ckpt)  # load both before timing
        for _ in range(args.repeats):
            for backend in times:
                t = time.perf_counter()
                maps = dense_maps(x, backend, ckpt)
                times[backend].append((time.perf_counter() - t) / args.batch)
                shape = tuple(maps.shape[1:])
                print(f"{label}: {backend} {shape} {1000 * times[backend][-1]:.0f} ms/image", flush=True)
                rows.append({"size": label, "backend": backend, "map": shape,
                             "bytes_float16_per_image": int(np.prod(shape)) * 2,
                             "ms_per_image": 1000 * times[backend][-1]})
        med = {b: float(np.median(t)) for b, t in times.items()}
        print(f"{label}: DINOv2 / XFeat time {med['dinov2'] / med['xfeat']:.1f}x", flush=True)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"checkpoint": args.checkpoint or "random ViT-S/14 weights", "batch": args.batch,
                               "torch_threads": 1, "machine": platform.processor() or platform.machine(),
                               "runs": rows}, indent=1))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
