"""Temporal resampling of a capture to the working rate, keeping the map back to source frames."""

from __future__ import annotations

import numpy as np


def select_frames(timestamps: np.ndarray, fps: float) -> np.ndarray:
    """Indices of the source frames nearest to a ``fps`` clock, in time order, without repeats.

    The clock starts at the first frame. A source slower than ``fps`` keeps every frame (a
    frame is never used twice); ``fps <= 0`` keeps every frame.
    """
    t = np.asarray(timestamps, dtype=np.float64)
    if len(t) == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(t, kind="stable")
    if fps <= 0:
        return order
    ts = t[order]
    ticks = ts[0] + np.arange(int(np.floor((ts[-1] - ts[0]) * fps + 1e-9)) + 1) / fps
    j = np.clip(np.searchsorted(ts, ticks), 1, max(len(ts) - 1, 1))
    if len(ts) > 1:
        j = np.where(np.abs(ticks - ts[j - 1]) <= np.abs(ticks - ts[j]), j - 1, j)
    else:
        j = np.zeros_like(j)
    return order[np.unique(j)]
