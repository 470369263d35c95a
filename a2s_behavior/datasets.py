"""The datasets a config names, as training and test motions (``cfg.data.dataset``):

- ``synthetic``: the synthetic world's ground truth: a world written by ``a2s-synth`` (``root``) or
  the same simulation without rendering (``videos`` × ``frames`` over ``days``); the last
  ``test_videos`` videos are held out.
- ``eth-ucy``: leave-one-scene-out: train on every other file, test on ``scene``'s.
- ``dog``: every clip; the last ``test_fraction`` of each is held out.
- ``motion``: motion files (docs/formats.md), e.g. written by reconstruction.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from a2s_behavior.adapters import dog_mocap, eth_ucy, synthetic
from a2s_behavior.config import DataConfig
from a2s_behavior.data import Motion, MotionError, load_motion

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"  # beside the repository, as the tests expect
# Bumped when an adapter's output changes, so that models trained on the old output retrain
# (``train`` compares it with the checkpoint's): eth-ucy 2 = headings from backward differences, causal.
DATA_VERSION = {"eth-ucy": 2}


def data_version(dataset: str) -> int:
    return DATA_VERSION.get(dataset, 1)


def load_split(d: DataConfig) -> tuple[list[Motion], list[Motion]]:
    """(train, test) motions of the dataset ``d`` names."""
    if d.dataset == "synthetic":
        motions = (synthetic.read_world(d.root) if d.root else
                   synthetic.simulate_world(d.videos, d.frames, seed=d.world_seed, days=d.days, fps=d.fps))
        if len(motions) <= d.test_videos:
            raise MotionError(f"synthetic world: {len(motions)} agent videos, not more than data.test_videos "
                              f"= {d.test_videos}; generate more videos or hold out fewer")
        return motions[:-d.test_videos], motions[-d.test_videos:]
    if d.dataset == "eth-ucy":
        return eth_ucy_split(d)
    if d.dataset == "dog":
        train, test = [], []
        for m in dog_mocap.read_all(d.root or SHARED / "dog-mocap", d.fps):
            cut = round(len(m) * (1 - d.test_fraction))
            train.append(m.slice(0, cut))
            test.append(m.slice(cut, len(m)))
        return train, test
    if not d.train_files:
        raise MotionError("data.dataset is 'motion' but data.train_files is empty: list the motion .npz files")
    return [load_motion(f) for f in d.train_files], [load_motion(f) for f in d.test_files]


def eth_ucy_split(d: DataConfig, test_scale: float = 1.0) -> tuple[list[Motion], list[Motion]]:
    """(train, test) motions of ETH/UCY with ``d.scene`` left out; ``test_scale`` multiplies the test files'
    coordinates (``eth_ucy.read_tracks``'s ``scale``: MID reads eth's at 0.6; 1: as written)."""
    train_files, test_files = eth_ucy.split(d.scene, d.root or SHARED / "eth-ucy")
    read = lambda files, scale: [m for f in files for m in eth_ucy.read_tracks(
        f, d.max_observers, heading_steps=d.heading_steps, history=d.history, scale=scale)]
    return read(train_files, 1.0), read(test_files, test_scale)


SKIP_SHORT = ("eth-ucy", "dog")  # datasets whose tracks shorter than a window are skipped, not refused


def usable(motions: list[Motion], frames: int) -> list[Motion]:
    """The motions long enough for one window (short tracks are common in ETH/UCY and the dog clips)."""
    return [m for m in motions if len(m) >= frames]


def eth_ucy_test_keys(d: DataConfig, rule: Literal["every", "social-gan"] = "every") -> set[tuple[str, int, int]]:
    """(file stem, pedestrian id, last observed frame id) of the standard test windows of ``d.scene``:
    every 8 + 12 span of a pedestrian (``rule`` "every", as Trajectron++, MID and AgentFormer cut them),
    or only those where at least two pedestrians are complete over the span ("social-gan", as its
    loader keeps them)."""
    _, test_files = eth_ucy.split(d.scene, d.root or SHARED / "eth-ucy")
    keys = set()
    for f in test_files:
        w = eth_ucy.test_windows(f, d.past, d.future, d.max_observers, min_agents=2 if rule == "social-gan" else 1)
        keys |= {(Path(f).stem, int(a), int(fr)) for a, fr in zip(w["agent_id"], w["frame_id"])}
    return keys


def eth_ucy_window_keys(motions: list[Motion], w) -> list[tuple[str, int, int]]:
    """The same key for each window of ``make_windows(motions, ...)`` (names ``stem/ped<id>_<run>``)."""
    steps = {src: eth_ucy.frame_step(src) for src in {m.source for m in motions}}
    out = []
    for mi, t in zip(w.motion, w.frame):
        m = motions[mi]
        stem, ped = m.name.split("/")
        frame_id = round(m.timestamps[t] / eth_ucy.DT * steps[m.source])
        out.append((stem, int(ped[3:].split("_")[0]), frame_id))
    return out
