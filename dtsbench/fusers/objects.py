"""Per-object motion compensation: move each moving object of the previous scan to where it is now.

Ego-motion alone aligns the static world; a car at 10 m/s is still a metre off in the next
10 Hz scan, so its points would match background (or nothing) there. ``compensate_objects``
takes the previous scan already in the current frame (ego-compensated) and the current scan:

1. drops the ground (points less than ``ground_clearance`` above the lowest point of their
   2 m bird's-eye cell, over both scans);
2. clusters the remaining points of both scans together by connected components of a
   bird's-eye occupancy grid (``cell`` metres, 8-connected): an object's previous and current
   positions overlap or touch, so they fall in one cluster;
3. for every object-sized cluster (both scans have ``min_points``, extent at most
   ``max_extent``) fits a planar rigid motion (yaw + x, y shift, plus a z shift) of its
   previous points onto its current points by ICP (nearest neighbours + Kabsch, from the
   centroid shift);
4. keeps the fit where it explains the cluster much better than no motion (mean residual
   below ``improvement`` x the ego-only residual, and a shift over ``min_shift``) and moves
   that cluster's previous points by it (all points over the cluster's cells, the low ones that
   step 1 dropped included).

Vectorised over points; the loop is over clusters (tens per scan).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ObjectMotion:
    """What ``compensate_objects`` found: per moved cluster, its previous-point indices and 4x4."""

    moved: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    clusters: int = 0

    @property
    def moved_points(self) -> int:
        return int(sum(len(i) for i, _ in self.moved))


def _ground_mask(z: np.ndarray, x: np.ndarray, y: np.ndarray, clearance: float,
                 cell: float = 2.0, extent: float = 100.0) -> np.ndarray:
    n = int(2 * extent / cell)
    ix = np.clip(((x + extent) / cell).astype(np.int64), 0, n - 1)
    iy = np.clip(((y + extent) / cell).astype(np.int64), 0, n - 1)
    key = ix * n + iy
    low = np.full(n * n, np.inf, np.float32)
    np.minimum.at(low, key, z.astype(np.float32))
    return z < low[key] + clearance


def _kabsch_2d(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """4x4 rigid motion (yaw about z, x/y/z shift) minimising |R P + t - Q| for paired rows."""
    cp, cq = P.mean(0), Q.mean(0)
    A = (P[:, :2] - cp[:2]).T @ (Q[:, :2] - cq[:2])
    U, _, Vt = np.linalg.svd(A)
    D = np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R2 = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:2, :2] = R2
    T[:2, 3] = cq[:2] - R2 @ cp[:2]
    T[2, 3] = cq[2] - cp[2]
    return T


def _apply(T: np.ndarray, P: np.ndarray) -> np.ndarray:
    return P @ T[:3, :3].T + T[:3, 3]


def fit_cluster_motion(P: np.ndarray, Q: np.ndarray, iterations: int = 10,
                       max_distance: float = 2.0, static_residual: float = 0.05,
                       max_points: int = 256) -> tuple[np.ndarray, float, float]:
    """ICP of cluster points P (previous) onto Q (current): (4x4, residual before, after),
    residuals as the mean nearest-neighbour distance truncated at 1 m (a median would miss an
    object sliding along itself, whose long faces still overlap). A cluster already within
    ``static_residual`` without motion is not fitted (identity); at most ``max_points`` evenly
    spaced points of P take part."""
    from scipy.spatial import cKDTree

    if P.shape[0] > max_points:
        P = P[np.linspace(0, P.shape[0] - 1, max_points).astype(np.int64)]
    tree = cKDTree(Q)
    d0, _ = tree.query(P)
    before = float(np.minimum(d0, 1.0).mean())
    T = np.eye(4)
    if before <= static_residual:
        return T, before, before
    T[:3, 3] = Q.mean(0) - P.mean(0)
    T[2, 3] = 0.0
    for _ in range(iterations):
        Pm = _apply(T, P)
        d, j = tree.query(Pm)
        keep = d < max(max_distance, 1e-3)
        if keep.sum() < 3:
            break
        T_step = _kabsch_2d(Pm[keep], Q[j[keep]])
        T = T_step @ T
        if np.linalg.norm(T_step[:3, 3]) < 1e-3:
            break
    d1, _ = tree.query(_apply(T, P))
    return T, before, float(np.minimum(d1, 1.0).mean())


def compensate_objects(
    prev_xyz: np.ndarray, cur_xyz: np.ndarray, *, cell: float = 0.3, extent: float = 60.0,
    ground_clearance: float = 0.3, min_points: int = 10, max_extent: float = 8.0,
    min_shift: float = 0.2, improvement: float = 0.7,
) -> tuple[np.ndarray, ObjectMotion]:
    """(prev_xyz with moving clusters moved onto their current positions, what was moved).

    Both inputs (N, 3) in the current sensor frame (the previous scan ego-compensated)."""
    from scipy import ndimage

    prev_xyz = np.asarray(prev_xyz, dtype=np.float64)
    cur_xyz = np.asarray(cur_xyz, dtype=np.float64)
    out = prev_xyz.copy()
    info = ObjectMotion()
    n_prev = prev_xyz.shape[0]
    if n_prev == 0 or cur_xyz.shape[0] == 0:
        return out, info
    both = np.concatenate([prev_xyz, cur_xyz])
    x, y, z = both[:, 0], both[:, 1], both[:, 2]
    inside = (np.abs(x) < extent) & (np.abs(y) < extent)
    keep = inside & ~_ground_mask(z, x, y, ground_clearance)
    n = int(np.ceil(2 * extent / cell))
    ix = np.clip(((x + extent) / cell).astype(np.int64), 0, n - 1)
    iy = np.clip(((y + extent) / cell).astype(np.int64), 0, n - 1)
    occ = np.zeros((n, n), dtype=bool)
    occ[ix[keep], iy[keep]] = True
    comp, n_comp = ndimage.label(occ, structure=np.ones((3, 3), dtype=bool))
    info.clusters = int(n_comp)
    if n_comp == 0:
        return out, info
    label = np.where(keep, comp[ix, iy], 0)
    lab_prev, lab_cur = label[:n_prev], label[n_prev:]
    cnt_prev = np.bincount(lab_prev, minlength=n_comp + 1)
    cnt_cur = np.bincount(lab_cur, minlength=n_comp + 1)
    slices = ndimage.find_objects(comp)
    sizes = np.array([[(s[0].stop - s[0].start) * cell, (s[1].stop - s[1].start) * cell]
                      for s in slices])
    ok = np.zeros(n_comp + 1, dtype=bool)
    ok[1:] = (cnt_prev[1:] >= min_points) & (cnt_cur[1:] >= min_points) & (sizes.max(1) <= max_extent)
    candidates = np.flatnonzero(ok)
    if candidates.size == 0:
        return out, info
    # Group point indices by cluster once (argsort), not one scan per cluster.
    order_p = np.argsort(lab_prev, kind="stable")
    start_p = np.searchsorted(lab_prev[order_p], np.arange(n_comp + 2))
    order_c = np.argsort(lab_cur, kind="stable")
    start_c = np.searchsorted(lab_cur[order_c], np.arange(n_comp + 2))
    comp_prev_all = np.where(inside[:n_prev], comp[ix[:n_prev], iy[:n_prev]], 0)
    for c in candidates:
        ip = order_p[start_p[c]:start_p[c + 1]]
        ic = order_c[start_c[c]:start_c[c + 1]]
        T, before, after = fit_cluster_motion(prev_xyz[ip], cur_xyz[ic])
        centre = prev_xyz[ip].mean(0)
        shift = float(np.linalg.norm(_apply(T, centre[None])[0, :2] - centre[:2]))
        if shift >= min_shift and after < improvement * before:
            # move every previous point over the cluster's cells, its low (ground-level) points too
            cells = np.flatnonzero(comp_prev_all == c)
            out[cells] = _apply(T, prev_xyz[cells])
            info.moved.append((cells, T))
    return out, info
