"""Pairwise consistency of loop closures: which loops a neighbouring loop confirms.

Two loops that close nearly the same place, (a1, b1) and (a2, b2) with a1, a2 and b1, b2 at most
``window`` steps apart along the same odometry chains, form a short cycle: loop 1, the odometry
from b1 to b2, loop 2 backwards, the odometry from a2 to a1. True loops close it up to their noise; a
false loop breaks it by whatever it is wrong by. The test needs no trust in the stated covariances'
scale: a pair's cycle error (squared, weighted by the two loops' information) is compared with the
median over all pairs, and most pairs join two true loops, because false loops rarely have a
neighbour at all. It is the local part of pairwise consistency maximisation (Mangelson et al., "Pairwise
Consistent Measurement Set Maximization for Robust Multi-Robot Map Merging", ICRA 2018), restricted
to loops whose chains are short enough that odometry drift between them is small; loops without a
consistent neighbour are not rejected here, only not vouched for (GNC decides; docs/graph.md).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass
class LoopSupport:
    pairs: int  # neighbour pairs tested
    consistent_pairs: int
    median_d2: float  # median cycle error over the pairs (the test's unit)
    neighbours: dict[int, int] = field(default_factory=dict)  # supported id -> its consistent neighbours

    @property
    def supported(self) -> set[int]:
        """Ids of the loops with at least one consistent neighbour."""
        return set(self.neighbours)


def odometry_chains(keys, edges) -> tuple[dict[int, np.ndarray], dict[int, int], dict[int, int]]:
    """Pose of every key in its odometry component's frame (composed along the known-inlier edges),
    the component's root key (its smallest) and the key's step count from the root (its place
    along a chain: keyframe keys need not be consecutive). ``edges``: (i, j, T_ij) of the
    non-robust edges."""
    adjacent: dict[int, list[tuple[int, np.ndarray]]] = {}
    for i, j, T in edges:
        adjacent.setdefault(i, []).append((j, T))
        adjacent.setdefault(j, []).append((i, np.linalg.inv(T)))
    pose, root, step = {}, {}, {}
    for r in sorted(keys):
        if r in pose:
            continue
        pose[r], root[r], step[r], frontier = np.eye(4), r, 0, [r]
        while frontier:  # breadth first, so the step count is the chain distance
            nxt = []
            for k in frontier:
                for n, T in adjacent.get(k, ()):
                    if n not in pose:
                        pose[n], root[n], step[n] = pose[k] @ T, r, step[k] + 1
                        nxt.append(n)
            frontier = nxt
    return pose, root, step


def loop_support(keys, odometry, loops, window: int = 2, k: float = 30.0, min_pairs: int = 10) -> LoopSupport:
    """Loops (id, i, j, T_ij, information) that a neighbouring loop closes a consistent cycle with.

    ``odometry``: (i, j, T_ij) of the known-inlier edges. A pair is consistent when its cycle error
    d^2 is at most ``k`` times the median d^2 over all pairs. With fewer than ``min_pairs`` pairs
    nothing is supported.
    """
    pose, root, step = odometry_chains(keys, odometry)
    # each loop as (a, b) with a < b, so neighbours line up end to end
    ids, a, b, Z, info = [], [], [], [], []
    for id_, i, j, T, inf in loops:
        flip = i > j
        ids.append(id_)
        a.append(j if flip else i)
        b.append(i if flip else j)
        Z.append(np.linalg.inv(T) if flip else T)
        info.append(inf)
    # neighbours: the same odometry chains at both ends, at most ``window`` steps apart along each
    sa, sb = [step[x] for x in a], [step[x] for x in b]
    cells: dict[tuple[int, int, int, int], list[int]] = {}
    for n in range(len(ids)):
        cells.setdefault((root[a[n]], sa[n] // window, root[b[n]], sb[n] // window), []).append(n)
    first, second = [], []
    for n in range(len(ids)):
        ca, cb = sa[n] // window, sb[n] // window
        for da in (-1, 0, 1):
            for db in (-1, 0, 1):
                for m in cells.get((root[a[n]], ca + da, root[b[n]], cb + db), ()):
                    if m > n and abs(sa[n] - sa[m]) <= window and abs(sb[n] - sb[m]) <= window:
                        first.append(n)
                        second.append(m)
    if len(first) < min_pairs:  # the median of a handful of pairs says nothing about the noise
        return LoopSupport(len(first), 0, float("nan"))
    n1, n2 = np.array(first), np.array(second)
    Pa1, Pa2 = np.stack([pose[a[n]] for n in first]), np.stack([pose[a[n]] for n in second])
    Pb1, Pb2 = np.stack([pose[b[n]] for n in first]), np.stack([pose[b[n]] for n in second])
    Zs, infos = np.stack(Z), np.stack(info)
    # loop 2 as loop 1 predicts it: inv(P_a2) P_a1 Z1 inv(P_b1) P_b2; the error in loop 2's frame
    predicted = np.linalg.inv(Pa2) @ Pa1 @ Zs[n1] @ np.linalg.inv(Pb1) @ Pb2
    E = np.linalg.inv(Zs[n2]) @ predicted
    xi = np.concatenate([Rotation.from_matrix(E[:, :3, :3]).as_rotvec(), E[:, :3, 3]], axis=1)
    # weighted by the mean of the two informations (PSD even where one is near-degenerate)
    W = 0.5 * (infos[n1] + infos[n2])
    d2 = np.einsum("ni,nij,nj->n", xi, W, xi)
    median = float(np.median(d2))
    ok = d2 <= max(k * median, 1e-12)  # a noise-free graph has median 0
    neighbours = Counter(ids[n] for n in np.concatenate([n1[ok], n2[ok]]))
    return LoopSupport(len(d2), int(ok.sum()), median, dict(neighbours))
