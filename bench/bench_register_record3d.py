"""The Record3D capture split into two halves registered as two videos, against the phone's poses.

`../shared/data/record3d-dance` (626 frames at 30 fps) is split at frame 313 into two Record3D
folders (symlinks; both share the original metadata, so both halves' device poses are in one ARKit
frame). Registration sees each half's poses only relative to its first frame (odometry), so where it
places the second half against the first is measured against where the phone put it: ATE over all
frames after one rigid alignment, and the second half's mean error.

    python bench/bench_register_record3d.py [--set KEY=VALUE ...] [--tag NAME]
        # writes bench/results/register_record3d[-NAME].json
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from a2s_slam.evaluate import align  # noqa: E402
from a2s_slam.geometry import rotation_angle  # noqa: E402
from a2s_slam.registration_store import load_registration  # noqa: E402
from register_common import register_args, register_fresh, result_file  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "record3d-dance"
WORK = ROOT / "bench" / "work" / "register-record3d"


def split() -> list[Path]:
    out = []
    for name, frames in (("first", range(0, 313)), ("second", range(313, 626))):
        d = WORK / "captures" / name
        (d / "rgbd").mkdir(parents=True)
        os.symlink(DATA / "metadata", d / "metadata")
        for n in frames:
            for k in (".jpg", ".depth", ".conf"):
                os.symlink(DATA / "rgbd" / f"{n}{k}", d / "rgbd" / f"{n}{k}")
        out.append(d)
    return out


def main():
    config, overrides, tag, _ = register_args("first")
    ws, report, seconds = register_fresh(WORK, split, config)
    regs = load_registration(ws)
    result = {"overrides": overrides, "register_s": seconds, "videos": report["videos"],
              "edges": report["edges"] | {"verification_failures": None}}
    if all(r.state == "registered" for r in regs.values()):
        est = np.concatenate([regs[n].T_world_cam for n in ("first", "second")])
        phone = np.concatenate([ws.video(n).poses("device") for n in ("first", "second")])
        aligned = np.einsum("ij,njk->nik", align(est, phone), est)
        err = np.linalg.norm(aligned[:, :3, 3] - phone[:, :3, 3], axis=1)
        rot = np.degrees([rotation_angle(a[:3, :3].T @ p[:3, :3]) for a, p in zip(aligned, phone)])
        second = np.arange(len(err)) >= len(regs["first"].T_world_cam)
        result |= {"ate_vs_phone_m": float(np.sqrt((err**2).mean())),
                   "second_half_translation_m": float(err[second].mean()),
                   "second_half_rotation_deg": float(rot[second].mean()), "frames": len(err)}
        print(f"ATE against the phone's poses {100 * result['ate_vs_phone_m']:.1f} cm; second half "
              f"{100 * result['second_half_translation_m']:.1f} cm, {result['second_half_rotation_deg']:.2f} deg")
    else:
        print("not registered:", {n: r.reason for n, r in regs.items() if r.state != "registered"})
    out = result_file("register_record3d", tag)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
