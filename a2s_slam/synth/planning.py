"""Paths on the occupancy grid: A* over free cells (8-connected), then string pulling with
line-of-sight checks, so a path is a short polyline whose every point keeps the walker's disc
clear of the furniture (``home.inflate`` gives the free cells for that disc)."""

import heapq
import math

import numpy as np

from a2s_slam.synth.home import Grid

_STEPS = [(-1, -1, math.sqrt(2)), (-1, 0, 1.0), (-1, 1, math.sqrt(2)), (0, -1, 1.0),
          (0, 1, 1.0), (1, -1, math.sqrt(2)), (1, 0, 1.0), (1, 1, math.sqrt(2))]


def nearest_free(free: np.ndarray, grid: Grid, xy) -> np.ndarray:
    """Centre of the free cell nearest to a world point (the point's own cell centre if free)."""
    r, c = grid.index(xy)
    if free[r, c]:
        return grid.centre_of(r, c)
    rows, cols = np.nonzero(free)
    centres = grid.centre_of(rows, cols)
    return centres[np.argmin(np.linalg.norm(centres - np.asarray(xy), axis=1))]


def astar(free: np.ndarray, start: tuple, goal: tuple) -> list[tuple] | None:
    """Cells (row, col) from start to goal through free cells, or None if unreachable."""
    ny, nx = free.shape
    if not (free[start] and free[goal]):
        return None
    g = {start: 0.0}
    came = {}
    heap = [(0.0, start)]
    gr, gc = goal
    while heap:
        _, cur = heapq.heappop(heap)
        if cur == goal:
            path = [cur]
            while cur in came:
                cur = came[cur]
                path.append(cur)
            return path[::-1]
        r, c = cur
        base = g[cur]
        for dr, dc, cost in _STEPS:
            nr, nc = r + dr, c + dc
            if not (0 <= nr < ny and 0 <= nc < nx) or not free[nr, nc]:
                continue
            if dr and dc and not (free[r, nc] and free[nr, c]):  # no corner cutting
                continue
            ng = base + cost
            if ng < g.get((nr, nc), math.inf):
                g[(nr, nc)] = ng
                came[(nr, nc)] = cur
                dy, dx = abs(nr - gr), abs(nc - gc)
                h = max(dx, dy) + (math.sqrt(2) - 1) * min(dx, dy)
                heapq.heappush(heap, (ng + h, (nr, nc)))
    return None


def line_free(free: np.ndarray, grid: Grid, a, b) -> bool:
    """Whether the segment a-b, sampled every half cell, stays in free cells."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / (0.5 * grid.cell))) + 1)
    pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    return bool(free[grid.index(pts)].all())


def plan(free: np.ndarray, grid: Grid, start_xy, goal_xy) -> np.ndarray | None:
    """Polyline (K, 2) from start_xy to the free cell nearest goal_xy, or None if unreachable."""
    start_xy = np.asarray(start_xy, dtype=np.float64)
    goal_xy = nearest_free(free, grid, goal_xy)
    s_cell = tuple(int(i) for i in grid.index(nearest_free(free, grid, start_xy)))
    cells = astar(free, s_cell, tuple(int(i) for i in grid.index(goal_xy)))
    if cells is None:
        return None
    pts = [start_xy] + [grid.centre_of(r, c) for r, c in cells[1:-1]] + [goal_xy]
    out, i = [pts[0]], 0
    while i < len(pts) - 1:  # string pulling: jump to the farthest point in sight
        j = i + 1
        while j + 1 < len(pts) and line_free(free, grid, pts[i], pts[j + 1]):
            j += 1
        out.append(pts[j])
        i = j
    return np.array(out)


def path_length(path: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def point_along(path: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Point at arc length s along the polyline and the unit tangent there."""
    seg = np.diff(path, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    for k, (d, L) in enumerate(zip(seg, lengths)):
        if s <= L or k == len(seg) - 1:
            if L < 1e-9:
                return path[k + 1].copy(), np.array([1.0, 0.0])
            u = min(max(s, 0.0), L) / L
            return path[k] + u * d, d / L
        s -= L
    return path[-1].copy(), np.array([1.0, 0.0])
