"""ETH/UCY pedestrian trajectories as ``Motion`` tracks, the leave-one-scene-out splits and the
standard 8 + 12 evaluation windows.

The files (``../shared/data/eth-ucy/*.txt``) hold one row per pedestrian per annotated frame:
``frame_id pedestrian_id x y``, metres in the scene's world frame. The real files are tab-separated
with the ids written as floats (``780.0<TAB>1.0<TAB>8.46<TAB>3.59``); spaces and commas are accepted too, ``#``
starts a comment, and any other number of columns is refused (the original ETH ``obsmat.txt``, with 8
columns in another order, is a different format).

Time: every file steps its frame ids by 10 between a pedestrian's consecutive rows (checked per file
by ``frame_step``; biwi_eth circulates in two versions, step 6 for the original annotation and step 10
for the one used by the Social-GAN / Trajectron++ benchmarks, which is the one here). Whatever the step,
one step is one benchmark sample: ``DT`` = 0.4 s (2.5 Hz), and ``timestamps = frame_id / step * DT``.
Note that biwi_eth's pedestrians then walk at a median 2.4 m/s against 0.5-1.5 m/s in the other files:
the step-10 version of ETH has been reported (Trajectron++ issue #67) to be an interpolation of the
step-6 one, in which case its true time step is 10/6 x 0.4 s. The benchmark uses 0.4 s and so does this
module (``dt`` overrides it).

A pedestrian is one ``Motion`` per run of consecutive steps (split where steps are missing; in these
files no pedestrian has a gap). Root: ``planar_pose`` at (x, y, 0) facing the velocity of the last
step (backward differences, so that a step's heading uses no later position: a window's ego frame
is its last observed step's pose; where slower than ``STILL_SPEED`` it keeps the previous heading).
Observers: the other pedestrians present at that step, nearest first, z = 0, NaN where fewer are
present.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from a2s_behavior.data import Motion, MotionError, hold_last, planar_pose

DT = 0.4  # seconds per annotation step (the benchmark's 2.5 Hz)
STILL_SPEED = 0.1  # m/s: slower than this the heading is held
DEFAULT_FOLDER = Path(__file__).resolve().parents[3] / "shared" / "data" / "eth-ucy"

# The five test scenes of the leave-one-scene-out protocol and their files (stems).
SCENES: dict[str, tuple[str, ...]] = {
    "eth": ("biwi_eth",),
    "hotel": ("biwi_hotel",),
    "univ": ("students001", "students003"),
    "zara1": ("crowds_zara01",),
    "zara2": ("crowds_zara02",),
}


# ------------------------------------------------------------------------------------- parsing

def read_rows(path: str | Path) -> np.ndarray:
    """(R, 4) float64 rows ``frame_id, pedestrian_id, x, y`` of one file, as written."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise MotionError(f"{path}: ETH/UCY file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise MotionError(f"{path}: cannot read it as text ({e})") from None
    rows = []
    for number, line in enumerate(text.splitlines(), 1):
        parts = line.split("#", 1)[0].replace(",", " ").split()
        if not parts:
            continue
        if len(parts) != 4:
            raise MotionError(f"{path}, line {number}: {len(parts)} columns, expected 4 "
                              f"(frame_id pedestrian_id x y): {line.strip()!r}")
        try:
            rows.append([float(p) for p in parts])
        except ValueError:
            raise MotionError(f"{path}, line {number}: not a number in {line.strip()!r}") from None
    if not rows:
        raise MotionError(f"{path}: no rows (expected lines 'frame_id pedestrian_id x y')")
    a = np.array(rows)
    bad = ~np.isfinite(a).all(1)
    if bad.any():
        raise MotionError(f"{path}: NaN or inf in {int(bad.sum())} row(s), first data row {int(np.argmax(bad)) + 1}")
    frac = (a[:, :2] != np.round(a[:, :2])).any(1)
    if frac.any():
        raise MotionError(f"{path}: frame or pedestrian id is not a whole number in data row "
                          f"{int(np.argmax(frac)) + 1}: {a[np.argmax(frac), :2]}")
    return a


def _step_of(rows: np.ndarray, where: str) -> int:
    """The frame-id step between a pedestrian's consecutive rows (the most common one)."""
    order = np.lexsort((rows[:, 0], rows[:, 1]))
    f, p = rows[order, 0].astype(np.int64), rows[order, 1].astype(np.int64)
    same = p[1:] == p[:-1]
    d = np.diff(f)[same]
    if (d == 0).any():
        i = order[1:][same][d == 0][0]
        raise MotionError(f"{where}: pedestrian {p[1:][same][d == 0][0]} appears twice in frame {int(rows[i, 0])}")
    if not len(d):  # nobody has two rows: fall back on the frames' own spacing
        d = np.diff(np.unique(f))
    if not len(d):
        return 1
    values, counts = np.unique(d, return_counts=True)
    return int(values[np.argmax(counts)])


class _Table:
    """One file on a dense grid of steps: ``xy[k, j]`` is pedestrian ``ids[j]`` at step ``k`` (NaN if absent)."""

    def __init__(self, path: str | Path):
        self.path = str(path)
        rows = read_rows(path)
        self.step = _step_of(rows, self.path)
        frames = rows[:, 0].astype(np.int64)
        self.frame0 = int(frames.min())
        off = (frames - self.frame0) % self.step
        if off.any():
            i = int(np.argmax(off != 0))
            raise MotionError(f"{self.path}: frame {frames[i]} (data row {i + 1}) is off the file's grid of frame "
                              f"{self.frame0} + k x {self.step}; the frames do not share one step")
        k = (frames - self.frame0) // self.step
        self.ids, j = np.unique(rows[:, 1].astype(np.int64), return_inverse=True)
        self.xy = np.full((int(k.max()) + 1, len(self.ids), 2), np.nan)
        self.xy[k, j] = rows[:, 2:4]
        self.rows = len(rows)

    def frame_of(self, k: np.ndarray | int) -> np.ndarray:
        return self.frame0 + np.asarray(k) * self.step

    def runs(self, j: int) -> list[tuple[int, int]]:
        """[start, stop) step ranges in which pedestrian ``ids[j]`` is present at every step."""
        present = np.isfinite(self.xy[:, j, 0]).astype(np.int8)
        edges = np.diff(np.concatenate([[0], present, [0]]))
        return list(zip(np.nonzero(edges == 1)[0].tolist(), np.nonzero(edges == -1)[0].tolist()))


def frame_step(path: str | Path) -> int:
    """The frame-id step between consecutive annotated samples of one file (10 in all the real files)."""
    return _step_of(read_rows(path), str(path))


# ------------------------------------------------------------------------------------- tracks

def heading_from_velocity(xy: np.ndarray, t: np.ndarray, still_speed: float = STILL_SPEED,
                          steps: int = 1) -> np.ndarray:
    """(N,) yaw of the velocity of a planar track, causal: at step k the mean velocity over the last
    ``steps`` steps, (xy[k] − xy[k−s]) / (t[k] − t[k−s]) with s = min(k, steps) (step 0 takes step 1's),
    held where slower than ``still_speed``."""
    if len(xy) < 2:
        return np.zeros(len(xy))
    k = np.arange(len(xy))
    back = np.maximum(k - steps, 0)
    back[0], k[0] = 0, 1
    v = (xy[k] - xy[back]) / (t[k] - t[back])[:, None]
    return hold_last(np.arctan2(v[:, 1], v[:, 0]), np.hypot(v[:, 0], v[:, 1]) >= still_speed)


def _nearest_others(table: _Table, max_others: int) -> tuple[np.ndarray, np.ndarray]:
    """At each step, each present pedestrian's others, nearest first: ``(index, values)`` where
    ``values[index[k, j]]`` (max_others, 2) belongs to pedestrian ``j`` at step ``k`` (NaN padded)."""
    present = np.isfinite(table.xy[..., 0])
    index = np.full(present.shape, -1, dtype=np.int64)
    index[present] = np.arange(int(present.sum()))
    values = np.full((int(present.sum()), max_others, 2), np.nan)
    for k in np.nonzero(present.sum(1) >= 2)[0]:
        j = np.nonzero(present[k])[0]
        pos = table.xy[k, j]
        d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
        np.fill_diagonal(d, np.inf)
        m = min(max_others, len(j) - 1)
        order = np.argsort(d, axis=1, kind="stable")[:, :m]
        values[index[k, j], :m] = pos[order]
    return index, values


# The history map (``read_tracks(history=True)``): HISTORY_CELLS x HISTORY_CELLS cells of HISTORY_CELL_M
# metres in the pedestrian's ego frame, from HISTORY_BEHIND metres behind it; the file's rows binned on a
# world grid of the same cell size.
HISTORY_CELLS = 16
HISTORY_CELL_M = 0.75
HISTORY_BEHIND = 3.0
HISTORY_DIRECTIONS = 8  # bins of the direction of motion, 45 degrees each


def history_maps(table: _Table, yaw: np.ndarray, dt: float = DT) -> tuple[np.ndarray, np.ndarray]:
    """``(index, values)``: ``values[index[k, j]]`` (1 + HISTORY_DIRECTIONS, H, W) float16 is, at step k for
    pedestrian j, where the file's pedestrians have been seen at steps 0..k (never later), cropped in that
    pedestrian's ego frame (x forward from ``-HISTORY_BEHIND`` m, y to its left, centred). Channel 0: the
    rows' density, log(1 + n) over log(1 + the busiest cell's n); channel 1 + e: the same for the rows
    moving (backward differences, faster than ``STILL_SPEED``) in the direction e × 45° from the ego x axis
    (bins of the world direction, turned by the pedestrian's heading with linear interpolation), so that
    two opposite streams on one pavement stay apart. ``yaw`` (steps, pedestrians) is each pedestrian's
    heading (NaN absent). Zero outside the file's extent; ``index`` is -1 where the pedestrian is absent."""
    xy = table.xy
    K, P = xy.shape[:2]
    D = HISTORY_DIRECTIONS
    seen = np.isfinite(xy[..., 0])
    # cells on multiples of the cell size, so that no cell depends on where later rows reach
    lo = (np.floor(np.nanmin(xy.reshape(-1, 2), 0) / HISTORY_CELL_M) - 1) * HISTORY_CELL_M
    shape = tuple(np.ceil((np.nanmax(xy.reshape(-1, 2), 0) - lo) / HISTORY_CELL_M).astype(int) + 2)
    counts = np.zeros(shape + (1 + D,))  # all rows, then by the world direction of motion
    vel = np.full_like(xy, np.nan)
    vel[1:] = (xy[1:] - xy[:-1]) / dt
    direction = np.round(np.nan_to_num(np.arctan2(vel[..., 1], vel[..., 0])) / (2 * np.pi / D)).astype(np.int64) % D
    moving = np.hypot(vel[..., 0], vel[..., 1]) > STILL_SPEED  # False where NaN
    n = HISTORY_CELLS
    axis = (np.arange(n) + 0.5) * HISTORY_CELL_M
    local = np.stack(np.meshgrid(axis - HISTORY_BEHIND, axis - n * HISTORY_CELL_M / 2, indexing="ij"), -1)
    index = np.full((K, P), -1, dtype=np.int64)
    index[seen] = np.arange(int(seen.sum()))
    out = np.zeros((int(seen.sum()), 1 + D, n, n), np.float16)
    for k in range(K):
        j = np.nonzero(seen[k])[0]
        if not len(j):
            continue
        go = moving[k, j]
        _splat(counts, (xy[k, j] - lo) / HISTORY_CELL_M - 0.5, np.zeros(len(j), int))
        _splat(counts, (xy[k, j[go]] - lo) / HISTORY_CELL_M - 0.5, 1 + direction[k, j[go]])
        density = np.log1p(counts) / np.log1p(counts[..., 0].max())
        c, s = np.cos(yaw[k, j]), np.sin(yaw[k, j])
        R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (J, 2, 2) ego -> world
        pts = np.einsum("jab,uvb->juva", R, local) + xy[k, j, None, None]  # crop cells in the world
        crop = _bilinear(density, (pts - lo) / HISTORY_CELL_M - 0.5)  # (J, n, n, 1 + D); cell centres at integers
        shift = yaw[k, j] / (2 * np.pi / D)  # ego bin e is world bin e + shift
        i0 = np.floor(shift).astype(int)
        f = (shift - i0)[:, None, None, None]
        bins = (np.arange(D)[None] + i0[:, None]) % D  # (J, D)
        world = crop[..., 1:]
        ego = (1 - f) * np.take_along_axis(world, bins[:, None, None], -1) \
            + f * np.take_along_axis(world, ((bins + 1) % D)[:, None, None], -1)
        out[index[k, j]] = np.moveaxis(np.concatenate([crop[..., :1], ego], -1), -1, 1)
    return index, out


def mirror_and_scale_maps(maps: torch.Tensor, flip: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """History maps (B, 1 + D, X, Y) of windows flipped left-right where ``flip`` is -1 (y reversed, the
    direction bin e becoming -e) and of a world ``scale`` times larger: the map at an ego point p reads the
    old map at p / scale (zero where that falls outside the crop), as ``history_maps`` crops them."""
    n, size = maps.shape[-1], maps.shape[-1] * HISTORY_CELL_M
    directions = maps.shape[1] - 1
    mirrored = maps.flip(-1)[:, [0] + [1 + (-e) % directions for e in range(directions)]]
    maps = torch.where(flip[:, None, None, None] < 0, mirrored, maps)
    centres = (torch.arange(n) + 0.5) * HISTORY_CELL_M
    x, y = centres - HISTORY_BEHIND, centres - size / 2  # the cells' ego coordinates (m), as history_maps
    s = scale[:, None, None]
    gx = ((x[None, :, None] / s + HISTORY_BEHIND) / size * 2 - 1).expand(-1, n, n)  # indexes dim X (rows)
    gy = (y[None, None, :] / s / (size / 2)).expand(-1, n, n)  # indexes dim Y (columns)
    grid = torch.stack([gy, gx], -1)  # grid_sample's (column, row) order, align_corners=False
    return F.grid_sample(maps.float(), grid.float(), mode="bilinear", padding_mode="zeros",
                         align_corners=False).to(maps.dtype)


def _splat(grid: np.ndarray, g: np.ndarray, channel: np.ndarray) -> None:
    """Add one count per point at fractional cell indices ``g`` (N, 2) into ``grid`` (X, Y, C), shared
    bilinearly among the four nearest cell centres (``_bilinear``'s inverse: no half-cell offset)."""
    i0 = np.floor(g).astype(int)
    f = g - i0
    for dx in (0, 1):
        for dy in (0, 1):
            w = (f[:, 0] if dx else 1 - f[:, 0]) * (f[:, 1] if dy else 1 - f[:, 1])
            np.add.at(grid, (i0[:, 0] + dx, i0[:, 1] + dy, channel), w)


def _bilinear(grid: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``grid`` (X, Y, C) sampled at fractional cell indices ``g`` (..., 2); zero outside."""
    i0 = np.floor(g).astype(int)
    f = g - i0
    out = 0.0
    for dx in (0, 1):
        for dy in (0, 1):
            i, j = i0[..., 0] + dx, i0[..., 1] + dy
            ok = (i >= 0) & (i < grid.shape[0]) & (j >= 0) & (j < grid.shape[1])
            w = (f[..., 0] if dx else 1 - f[..., 0]) * (f[..., 1] if dy else 1 - f[..., 1]) * ok
            out = out + w[..., None] * grid[np.clip(i, 0, grid.shape[0] - 1), np.clip(j, 0, grid.shape[1] - 1)]
    return out


def read_tracks(path: str | Path, max_others: int = 8, dt: float = DT, heading_steps: int = 1,
                history: bool = False, scale: float = 1.0) -> list[Motion]:
    """One ``Motion`` per pedestrian per run of consecutive steps, in pedestrian-id order; named
    ``<file stem>/ped<id>_<run>``. Timestamps ``frame_id / step * dt`` seconds; observers (N, max_others, 3);
    headings from the last ``heading_steps`` steps (``heading_from_velocity``); with ``history``, each
    frame's ``context`` is its ``history_maps`` crop (9, H, W). ``scale`` multiplies the file's
    coordinates before anything else (MID and EqMotion read eth's test file at 0.6 and 0.625; 1: as written)."""
    table = _Table(path)
    table.xy *= scale
    index, others = _nearest_others(table, max_others)
    stem = Path(path).stem
    times = table.frame_of(np.arange(len(table.xy))) / table.step * dt  # seconds of each step
    yaws = np.full(table.xy.shape[:2], np.nan)
    for j in range(len(table.ids)):
        for a, b in table.runs(j):
            yaws[a:b, j] = heading_from_velocity(table.xy[a:b, j], times[a:b], STILL_SPEED, heading_steps)
    maps = history_maps(table, yaws, dt) if history else None
    out = []
    for j, pid in enumerate(table.ids):
        for run, (a, b) in enumerate(table.runs(j)):
            xy, t, yaw = table.xy[a:b, j], times[a:b], yaws[a:b, j]
            obs = np.concatenate([others[index[a:b, j]], np.zeros((b - a, max_others, 1))], axis=-1)
            obs[np.isnan(obs[..., 0]), 2] = np.nan
            out.append(Motion(name=f"{stem}/ped{pid}_{run}", timestamps=t,
                              T_world_agent=planar_pose(np.c_[xy, np.zeros(b - a)], yaw),
                              observers=obs, source=str(path),
                              context=None if maps is None else maps[1][maps[0][a:b, j]]))
    return out


# ------------------------------------------------------------------------------------- protocol

def split(scene: str, folder: str | Path | None = None) -> tuple[list[Path], list[Path]]:
    """Leave-one-scene-out: ``(train_files, test_files)`` for one of ``SCENES``.

    Test: that scene's files. Train: every other ``*.txt`` in ``folder`` (default: the shared data
    folder beside the repository), so it includes ``uni_examples`` and ``crowds_zara03``, which are
    never test files. For "univ" the test files students001 and students003 are thus not in training,
    but uni_examples (the same place, another time) is; for "zara1"/"zara2" the other Zara files are in
    training. Both are as in the usual benchmark setup (the same places at other times may be learnt)."""
    key = scene.lower()
    if key not in SCENES:
        raise ValueError(f"unknown ETH/UCY scene {scene!r}; choose one of {', '.join(SCENES)}")
    folder = Path(folder) if folder is not None else DEFAULT_FOLDER
    if not folder.is_dir():
        raise MotionError(f"{folder}: no ETH/UCY folder there (pass folder=... with the *.txt files)")
    files = sorted(folder.glob("*.txt"))
    test = [folder / f"{stem}.txt" for stem in SCENES[key]]
    missing = [p.name for p in test if not p.exists()]
    if missing:
        raise MotionError(f"{folder}: the {key} test file(s) {', '.join(missing)} are missing")
    return [p for p in files if p not in test], test


def test_windows(path: str | Path, obs: int = 8, pred: int = 12, max_others: int = 8,
                 min_agents: int = 1) -> dict[str, np.ndarray]:
    """The standard evaluation windows of one file: every ``obs + pred`` consecutive steps of one
    pedestrian (stride 1), cut from the same runs as ``read_tracks``; frame-major order.

    Returns ``frame_id (N,)`` (the last observed step's), ``agent_id (N,)``, ``past (N, obs, 2)``,
    ``future (N, pred, 2)`` and ``others (N, obs, max_others, 2)``, metres, world frame. ``others`` are
    the pedestrians seen in any observed step: first those present at the last observed step, nearest
    first, then those last seen one step earlier, and so on (by distance at their last seen step); NaN
    where absent. ``min_agents`` keeps only windows whose span has at least that many complete
    pedestrians: the Social-GAN loader (used by most published numbers) keeps a span only with >= 2."""
    if obs < 1 or pred < 1:
        raise ValueError(f"obs and pred must be at least 1 (got obs={obs}, pred={pred})")
    table = _Table(path)
    span = obs + pred
    starts: list[int] = []
    cols: list[int] = []
    for j in range(len(table.ids)):
        for a, b in table.runs(j):
            s = np.arange(a, b - span + 1)
            starts.extend(s.tolist())
            cols.extend([j] * len(s))
    starts_a, cols_a = np.array(starts, dtype=np.int64), np.array(cols, dtype=np.int64)
    if min_agents > 1 and len(starts_a):
        per_start = np.bincount(starts_a, minlength=len(table.xy))
        keep = per_start[starts_a] >= min_agents
        starts_a, cols_a = starts_a[keep], cols_a[keep]
    order = np.lexsort((table.ids[cols_a], starts_a))
    starts_a, cols_a = starts_a[order], cols_a[order]
    n, P = len(starts_a), len(table.ids)
    steps = starts_a[:, None] + np.arange(span)
    track = table.xy[steps, cols_a[:, None]]  # (n, span, 2)
    others = np.full((n, obs, max_others, 2), np.nan)
    for s in np.unique(starts_a):
        w = np.nonzero(starts_a == s)[0]
        sub = table.xy[s:s + obs]  # (obs, P, 2)
        present = np.broadcast_to(np.isfinite(sub[..., 0]), (len(w), obs, P)).copy()
        present[np.arange(len(w)), :, cols_a[w]] = False
        seen = present.any(1)  # (w, P)
        last = obs - 1 - np.argmax(present[:, ::-1], axis=1)  # last observed step each is seen at
        pos = sub[last, np.arange(P)]  # (w, P, 2)
        dist = np.linalg.norm(pos - track[w, obs - 1][:, None], axis=-1)
        key = np.where(seen, (obs - 1 - last) * 1e9 + dist, np.inf)
        m = min(max_others, P)
        pick = np.argsort(key, axis=1, kind="stable")[:, :m]
        got = np.take_along_axis(np.isfinite(key), pick, 1)  # (w, m)
        vals = np.transpose(sub[:, pick], (1, 0, 2, 3))  # (w, obs, m, 2)
        vals[~np.broadcast_to(got[:, None], vals.shape[:3])] = np.nan
        others[w, :, :m] = vals
    return {"frame_id": table.frame_of(starts_a + obs - 1), "agent_id": table.ids[cols_a],
            "past": track[:, :obs], "future": track[:, obs:], "others": others}


test_windows.__test__ = False  # a library function, not a pytest test, even when imported into one
