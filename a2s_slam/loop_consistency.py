"""Pairwise consistency of loop closures: which loops a neighbouring loop confirms.

Two loops that close nearly the same place, (a1, b1) and (a2, b2) with a1, a2 and b1, b2 at most
``window`` steps apart along the same odometry chains, form a short cycle: loop 1, the odometry
from b1 to b2, loop 2 backwards, the odometry from a2 to a1. True loops close it up to their noise; a
false loop breaks it by whatever it is wrong by. A pair's cycle error is weighted by the cycle's
covariance, composed to first order from both loops' and both odometry stretches' (each moved into
the cycle's frame by its adjoint), as pairwise consistency maximisation does (Mangelson et al.,
"Pairwise Consistent Measurement Set Maximization for Robust Multi-Robot Map Merging", ICRA 2018):
where the loops are far tighter than the odometry between them (cubicle's two-step loops), the
odometry's noise dominates the cycle, and weighting by the loops alone made every such pair look
inconsistent. The test needs no trust in the covariances' overall scale: the squared error is
compared with the median over all pairs, and most pairs join two true loops, because false loops
rarely have a neighbour at all. It is the local part of PCM, restricted to loops whose chains are
short enough that odometry drift between them is small; loops without a consistent neighbour are
not rejected here, only not vouched for (GNC decides; docs/graph.md).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from a2s_slam.geometry import adjoint


@dataclass
class LoopSupport:
    pairs: int  # neighbour pairs tested
    consistent_pairs: int
    median_d2: float  # median cycle error over the pairs (the test's unit)
    neighbours: dict[int, int] = field(default_factory=dict)  # supported id -> its consistent neighbours
    bound: float = float("nan")  # a pair is consistent up to this multiple of the median

    @property
    def supported(self) -> set[int]:
        """Ids of the loops with at least one consistent neighbour."""
        return set(self.neighbours)


def _transport(T: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Ad(T) cov Ad(T)^T."""
    A = adjoint(T)
    return A @ cov @ np.swapaxes(A, -1, -2)


def odometry_chains(keys, edges) -> tuple[dict[int, np.ndarray], dict[int, int], dict[int, int],
                                          dict[int, tuple[int, np.ndarray, np.ndarray]]]:
    """Pose of every key in its odometry component's frame (composed along the known-inlier edges),
    the component's root key (its smallest), the key's step count from the root (its place along a
    chain: keyframe keys need not be consecutive) and its link to its parent in that spanning tree:
    (parent, T_parent_key, covariance of T_parent_key under a right perturbation). ``edges``:
    (i, j, T_ij, information) of the non-robust edges."""
    adjacent: dict[int, list[tuple[int, np.ndarray, np.ndarray]]] = {}
    for i, j, T, info in edges:
        cov = np.linalg.pinv(info, hermitian=True)
        adjacent.setdefault(i, []).append((j, T, cov))
        adjacent.setdefault(j, []).append((i, np.linalg.inv(T), _transport(T, cov)))  # inv(T e^x) = inv(T) e^(-Ad(T) x)
    pose, root, step, parent = {}, {}, {}, {}
    for r in sorted(keys):
        if r in pose:
            continue
        pose[r], root[r], step[r], frontier = np.eye(4), r, 0, [r]
        while frontier:  # breadth first, so the step count is the chain distance
            nxt = []
            for k in frontier:
                for n, T, cov in adjacent.get(k, ()):
                    if n not in pose:
                        pose[n], root[n], step[n], parent[n] = pose[k] @ T, r, step[k] + 1, (k, T, cov)
                        nxt.append(n)
            frontier = nxt
    return pose, root, step, parent


def _relative_covariance(u: int, v: int, pose, step, parent) -> np.ndarray:
    """Covariance of the odometry-composed T_uv = inv(P_u) P_v (right perturbation), along the
    spanning tree: up from u to the lowest common ancestor, then down to v (a few edges: the pair
    test calls it only for keys at most ``window`` steps apart)."""
    pu, pv = [u], [v]  # each side's path up, until they meet
    while pu[-1] != pv[-1]:
        side = pu if step[pu[-1]] >= step[pv[-1]] else pv
        side.append(parent[side[-1]][0])

    def down(path):  # covariance of T_common_k for the path's first key k, composed from the common end
        cov = np.zeros((6, 6))
        for k in reversed(path[:-1]):
            _, T, c = parent[k]
            cov = _transport(np.linalg.inv(T), cov) + c  # T_ck e^x = T_cp e^x1 T_pk e^x2: x = Ad(inv T_pk) x1 + x2
        return cov
    common = pu[-1]
    T_cu, T_cv = np.linalg.inv(pose[common]) @ pose[u], np.linalg.inv(pose[common]) @ pose[v]
    cov_uc = _transport(T_cu, down(pu))  # T_uc = inv(T_cu)
    return _transport(np.linalg.inv(T_cv), cov_uc) + down(pv)  # T_uv = T_uc T_cv


def loop_support(keys, odometry, loops, window: int = 2, k: float = 30.0, min_pairs: int = 10,
                 z: float | None = None) -> LoopSupport:
    """Loops (id, i, j, T_ij, information) that a neighbouring loop closes a consistent cycle with.

    ``odometry``: (i, j, T_ij, information) of the known-inlier edges. A pair is consistent when its
    cycle error d^2 (Mahalanobis, under the cycle's composed covariance) is at most ``k`` times the
    median d^2 over all pairs, or (``z`` given) when its log is at most ``z`` robust standard
    deviations above the median log: the bound of a log-normal fitted to the pairs by median and
    MAD, so that it widens with the errors' spread (heavy-tailed true pairs) and narrows where they
    are chi-square-like. With fewer than ``min_pairs`` pairs nothing is supported.
    """
    pose, root, step, parent = odometry_chains(keys, odometry)
    # each loop as (a, b) with a < b, so neighbours line up end to end
    ids, a, b, Z, covs = [], [], [], [], []
    for id_, i, j, T, inf in loops:
        flip = i > j
        ids.append(id_)
        a.append(j if flip else i)
        b.append(i if flip else j)
        Z.append(np.linalg.inv(T) if flip else T)
        cov = np.linalg.pinv(inf, hermitian=True)
        covs.append(_transport(T, cov) if flip else cov)  # inv(T e^x) = inv(T) e^(-Ad(T) x)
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
    Zs, covs = np.stack(Z), np.stack(covs)
    # loop 2 as loop 1 predicts it: O_a Z1 O_b with O_a = inv(P_a2) P_a1, O_b = inv(P_b1) P_b2; the
    # error E = inv(Z2) O_a Z1 O_b in loop 2's frame
    Oa = np.linalg.inv(Pa2) @ Pa1
    Ob = np.linalg.inv(Pb1) @ Pb2
    E = np.linalg.inv(Zs[n2]) @ Oa @ Zs[n1] @ Ob
    xi = np.concatenate([Rotation.from_matrix(E[:, :3, :3]).as_rotvec(), E[:, :3, 3]], axis=1)
    # its covariance to first order (E ~ I): Z2's own, O_a's moved through Z1 O_b, Z1's through
    # O_b, and O_b's
    cov_a = np.stack([_relative_covariance(a[m], a[n], pose, step, parent) for n, m in zip(first, second)])
    cov_b = np.stack([_relative_covariance(b[n], b[m], pose, step, parent) for n, m in zip(first, second)])
    inv_Ob = np.linalg.inv(Ob)
    cov = (covs[n2] + _transport(inv_Ob @ np.linalg.inv(Zs[n1]), cov_a) + _transport(inv_Ob, covs[n1]) + cov_b)
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2)) + 1e-12 * np.eye(6)
    d2 = np.einsum("ni,ni->n", xi, np.linalg.solve(cov, xi[..., None])[..., 0])
    median = float(np.median(d2))
    if z is not None:
        logs = np.log(np.maximum(d2, 1e-300))
        k = float(np.exp(z * 1.4826 * np.median(np.abs(logs - np.median(logs)))))
    ok = d2 <= max(k * median, 1e-12)  # a noise-free graph has median 0
    neighbours = Counter(ids[n] for n in np.concatenate([n1[ok], n2[ok]]))
    return LoopSupport(len(d2), int(ok.sum()), median, dict(neighbours), float(k))
