"""``a2s-synth``: generate a synthetic home with an agent, filmed like a phone, with ground truth."""

import argparse
import sys
import time
from pathlib import Path

from a2s_slam.synth.presets import PRESETS, get_preset

EXAMPLES = """\
examples:
  a2s-synth --preset tiny --out /tmp/tiny            # 3 short videos + walkthrough, seconds
  a2s-synth --preset demo --out data/demo --seed 1    # the demo input of `make demo`
  a2s-synth --preset demo --agent person --out data/person   # the biped instead of the cat
  a2s-synth --preset month --out data/month           # 26 videos, ~15,000 frames (scale tests)

output: one Record3D export folder per video (00_walkthrough first, then NN_dayDD), each with a
ground_truth.npz beside rgbd/, and world.json describing the whole world. Format: docs/formats.md.
"""


def _preset_table() -> str:
    rows = [f"  {p.name:6s} {p.videos:3d} videos x {p.frames:4d} frames + walkthrough {p.walkthrough_frames:4d}, "
            f"{p.width}x{p.height}, {p.days} days" for p in PRESETS.values()]
    return "presets:\n" + "\n".join(rows)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="a2s-synth", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Generate a synthetic world: a furnished room, an agent (cat, dog or person) living in it "
                    "under a behaviour policy that depends on the scene, the observer and the past, filmed by a "
                    "hand-held phone (RGB, noisy depth, confidence) over several days. Writes Record3D exports "
                    "plus exact ground truth (camera poses, 25 bone transforms, masks, policy labels, geometry).",
        epilog=_preset_table() + "\n\n" + EXAMPLES)
    p.add_argument("--preset", required=True, choices=sorted(PRESETS), help="size of the world")
    p.add_argument("--out", required=True, type=Path, help="output folder (created; videos in it are replaced)")
    p.add_argument("--seed", type=int, default=0, help="random seed; the same seed gives identical output")
    p.add_argument("--agent", choices=["cat", "dog", "person"], default=None, help="agent (default: the preset's, cat)")
    p.add_argument("--videos", type=int, default=None, help="override the number of agent videos")
    p.add_argument("--frames", type=int, default=None, help="override the frames per agent video")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from a2s_slam.synth.generate import generate  # after parsing, so --help is instant

    preset = get_preset(args.preset, agent=args.agent, videos=args.videos, frames=args.frames)
    t0 = time.perf_counter()
    world = generate(preset, args.out, seed=args.seed, progress=not args.quiet)
    if not args.quiet:
        n = sum(v["frames"] for v in world["videos"])
        print(f"wrote {len(world['videos'])} videos ({n} frames) to {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
