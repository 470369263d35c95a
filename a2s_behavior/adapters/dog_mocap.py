"""Dog motion capture (``../shared/data/dog-mocap/dog_*_joint_pos.txt``) as ``Motion`` tracks.

Each line is one frame at 60 Hz: 81 comma-separated numbers = 27 joints x (x, y, z), metres, y up.
Every clip starts with its root at (0, h, 0) and the dog walks mostly along +z (y-up frame).

Joints, worked out from the data (mean offsets from the pelvis in the body's own frame over the
frames where the dog moves faster than 0.3 m/s, heights above the floor, and the side of the walking
direction each chain lies on; all 15 clips agree):

- 0 root = pelvis (0.45 m high when walking). Joint 1 equals joint 0 in every frame of every clip.
- 2 mid-spine, 3 base of the neck (between the shoulders), 4 head, 5 snout tip: a chain going
  forward (0.18, 0.40, 0.51, 0.63 m ahead of the pelvis) and up (0.42, 0.42, 0.46, 0.48 m high: the
  snout is the highest joint).
- 6-10 front left leg (6 shoulder ... 10 toe), 11-15 front right leg (both 0.31-0.43 m ahead),
  16-19 hind left leg (16 hip ... 19 toe), 20-23 hind right leg (both about at the pelvis): chains
  going down to the floor. 6-10 and 16-19 lie 1-8 cm to the left of the pelvis -> neck direction
  (left = up x forward), 11-15 and 20-23 2-11 cm to the right.
- 24-26 tail: behind the pelvis (0.07, 0.15, 0.22 m).
- Feet = the toe ends 10, 15, 19, 23: the lowest joints (3-5 cm above the floor on average while
  moving; the lowest toe of a frame is typically within 2 cm of it).

These agree with the pelvis = 0, neck = 3, toes = 10, 15, 19, 23 used by the published retargeting of
this data to legged robots. The heading is the pelvis -> neck (0 -> 3) direction on the floor: the
body's axis, which also holds when the dog turns on the spot or backs up (the velocity does not).

Conversion to z up: ``(x, y, z)_yup -> (x, -z, y)``, a +90 degree rotation about x (det +1, so left
stays left); the dog then walks mostly along -y. The floor is put at z = 0 using a low percentile of
the four toes' heights over the clip.

Note the files are the untrimmed takes: several (run00, run04, walk05, walk06, ...) are mostly the dog
sitting or lying (pelvis ~0.08 m high); ``dog_clips_info.txt`` lists trims, which are not applied here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from a2s_behavior.data import Motion, MotionError, hold_last, planar_pose, resample

SOURCE_FPS = 60.0
N_JOINTS = 27
PELVIS = 0
SPINE = 2
NECK = 3
HEAD = 4
SNOUT = 5
FRONT_LEFT = (6, 7, 8, 9, 10)
FRONT_RIGHT = (11, 12, 13, 14, 15)
HIND_LEFT = (16, 17, 18, 19)
HIND_RIGHT = (20, 21, 22, 23)
TAIL = (24, 25, 26)
FEET = (10, 15, 19, 23)  # front left, front right, hind left, hind right toes
LEFT_SIDE = FRONT_LEFT + HIND_LEFT
RIGHT_SIDE = FRONT_RIGHT + HIND_RIGHT
FLOOR_PERCENTILE = 2.0  # of the toes' heights over a clip: the floor
MIN_AXIS = 0.05  # m: a pelvis -> neck vector shorter than this on the floor gives no heading

# (x, y, z)_yup -> (x, -z, y)_zup: +90 degrees about x.
R_ZUP_FROM_YUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def clip_name(path: str | Path) -> str:
    """``dog_walk00_joint_pos.txt`` -> ``dog_walk00``."""
    stem = Path(path).stem
    return stem.removesuffix("_joint_pos")


def read_joints_yup(path: str | Path) -> np.ndarray:
    """(N, 27, 3) joint positions as stored (60 Hz, y up)."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise MotionError(f"{path}: dog mocap file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise MotionError(f"{path}: cannot read it as text ({e})") from None
    frames = []
    for number, line in enumerate(lines, 1):
        parts = [p for p in line.split(",") if p.strip()]
        if not parts:
            continue
        if len(parts) != 3 * N_JOINTS:
            raise MotionError(f"{path}, line {number}: {len(parts)} values, expected {3 * N_JOINTS} "
                              f"({N_JOINTS} joints x xyz, comma-separated)")
        try:
            frames.append([float(p) for p in parts])
        except ValueError:
            raise MotionError(f"{path}, line {number}: not a number among its values") from None
    if len(frames) < 2:
        raise MotionError(f"{path}: {len(frames)} frame(s); a clip needs at least 2")
    a = np.array(frames).reshape(-1, N_JOINTS, 3)
    if not np.isfinite(a).all():
        bad = np.nonzero(~np.isfinite(a).all((1, 2)))[0]
        raise MotionError(f"{path}: NaN or inf in {len(bad)} frame(s), first line {int(bad[0]) + 1}")
    return a


def to_z_up(joints_yup: np.ndarray) -> np.ndarray:
    """y-up positions (..., 3) to z up, floor not yet moved."""
    return joints_yup @ R_ZUP_FROM_YUP.T


def body_heading(joints: np.ndarray) -> np.ndarray:
    """(N,) yaw of the pelvis -> neck direction on the floor (z up); where that is near vertical, the
    last frame's where it was not (before any such frame, the yaw as it is: never a later frame's)."""
    axis = joints[:, NECK, :2] - joints[:, PELVIS, :2]
    yaw = np.arctan2(axis[:, 1], axis[:, 0])
    ok = np.hypot(axis[:, 0], axis[:, 1]) >= MIN_AXIS
    return hold_last(yaw, ok)


def read_clip(path: str | Path, fps: float | None = 10.0) -> Motion:
    """One clip as a ``Motion``: z up, floor at 0, ``joints`` (N, 27, 3), root at the pelvis facing the
    body's heading, timestamps ``frame / 60``; resampled to ``fps`` (``None`` keeps 60 Hz)."""
    joints = to_z_up(read_joints_yup(path))
    joints[..., 2] -= np.percentile(joints[:, list(FEET), 2], FLOOR_PERCENTILE)
    m = Motion(name=clip_name(path), timestamps=np.arange(len(joints)) / SOURCE_FPS,
               T_world_agent=planar_pose(joints[:, PELVIS], body_heading(joints)), joints=joints,
               source=str(path))
    return resample(m, fps) if fps is not None else m


def read_all(folder: str | Path, fps: float | None = 10.0) -> list[Motion]:
    """Every ``dog_*_joint_pos.txt`` clip in ``folder``, sorted by name."""
    folder = Path(folder)
    files = sorted(folder.glob("dog_*_joint_pos.txt"), key=clip_name)
    if not files:
        raise MotionError(f"{folder}: no dog_*_joint_pos.txt clips there")
    return [read_clip(f, fps) for f in files]
