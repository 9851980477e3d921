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

Vectorised over points and clusters: one ICP for all clusters at once (``fit_cluster_motions``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numba as nb
import numpy as np


@dataclass
class ObjectMotion:
    """What ``compensate_objects`` found: per moved cluster, its previous-point indices and 4x4."""

    moved: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    clusters: int = 0

    @property
    def moved_points(self) -> int:
        return int(sum(len(i) for i, _ in self.moved))


@nb.njit(cache=True, nogil=True)
def _cell_min(key, z, ncell):
    """Lowest z of every cell key (inf where empty), one pass."""
    low = np.full(ncell, np.inf, np.float32)
    for i in range(key.shape[0]):
        k = key[i]
        if z[i] < low[k]:
            low[k] = z[i]
    return low


def _ground_mask(z: np.ndarray, x: np.ndarray, y: np.ndarray, clearance: float,
                 cell: float = 2.0, extent: float = 100.0) -> np.ndarray:
    n = int(2 * extent / cell)
    ix = np.clip(((x + extent) / cell).astype(np.int64), 0, n - 1)
    iy = np.clip(((y + extent) / cell).astype(np.int64), 0, n - 1)
    key = ix * n + iy
    low = _cell_min(key, z.astype(np.float32), n * n)
    return z < low[key] + clearance


def _kabsch_2d(P: np.ndarray, Q: np.ndarray, cid: np.ndarray, k: int) -> np.ndarray:
    """(k, 4, 4) rigid motions (yaw about z, x/y/z shift), the one of cluster c minimising
    |R P + t - Q| over the paired rows of ``cid == c`` (identity where a cluster has none)."""
    cnt = np.bincount(cid, minlength=k).astype(np.float64)
    w = np.maximum(cnt, 1.0)
    cp = np.stack([np.bincount(cid, P[:, j], k) for j in range(3)], 1) / w[:, None]
    cq = np.stack([np.bincount(cid, Q[:, j], k) for j in range(3)], 1) / w[:, None]
    a = P[:, :2] - cp[cid, :2]
    b = Q[:, :2] - cq[cid, :2]
    A = np.stack([np.bincount(cid, a[:, i] * b[:, j], k) for i in range(2) for j in range(2)],
                 1).reshape(k, 2, 2)
    U, _, Vt = np.linalg.svd(A)
    V = np.swapaxes(Vt, 1, 2)
    Ut = np.swapaxes(U, 1, 2)
    sign = np.sign(np.linalg.det(V @ Ut))
    V[:, :, 1] *= np.where(sign == 0, 1.0, sign)[:, None]
    R2 = V @ Ut
    T = np.tile(np.eye(4), (k, 1, 1))
    has = cnt > 0
    T[has, :2, :2] = R2[has]
    T[has, :2, 3] = cq[has, :2] - np.einsum("kij,kj->ki", R2[has], cp[has, :2])
    T[has, 2, 3] = cq[has, 2] - cp[has, 2]
    return T


def _apply_each(T: np.ndarray, P: np.ndarray, cid: np.ndarray) -> np.ndarray:
    """Row i of P moved by T[cid[i]] (T: (k, 4, 4))."""
    return np.einsum("nij,nj->ni", T[cid, :3, :3], P) + T[cid, :3, 3]


def fit_cluster_motions(P: np.ndarray, p_cid: np.ndarray, Q: np.ndarray, q_cid: np.ndarray,
                        k: int, iterations: int = 10, max_distance: float = 2.0,
                        static_residual: float = 0.05, max_points: int = 256,
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ICP of every cluster's previous points onto its current points, all clusters at once:
    ((k, 4, 4) motions, residual before, residual after), residuals as the mean
    nearest-neighbour distance truncated at 1 m (a median would miss an object sliding along
    itself, whose long faces still overlap). Rows of P and Q belong to cluster ``p_cid`` /
    ``q_cid`` (0..k-1, each cluster's rows contiguous in P); one cKDTree holds every cluster's
    Q with the cluster number as a fourth, far-apart coordinate, so no match crosses clusters.
    A cluster already within ``static_residual`` without motion is not fitted (identity); at
    most ``max_points`` evenly spaced points of each cluster's P take part. Each cluster starts
    from its centroid shift (x, y) and stops when its step moves less than 1 mm."""
    from scipy.spatial import cKDTree

    # at most max_points evenly spaced rows of each cluster's P
    cnt = np.bincount(p_cid, minlength=k)
    first = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    take = np.minimum(cnt, max_points)
    cid = np.repeat(np.arange(k), take)
    rank = np.arange(cid.size) - np.repeat(np.cumsum(take) - take, take)
    step = (cnt[cid] - 1) / np.maximum(take[cid] - 1, 1)
    P = P[first[cid] + (rank * step).astype(np.int64)]
    far = 10.0 * (max_distance + 1.0) + 1e3 * (1.0 + np.abs(Q).max(initial=0.0))
    tree = cKDTree(np.concatenate([Q, (q_cid * far)[:, None]], 1))

    def nearest(X, ids, bound):
        # bounded queries prune most of the tree; a distance beyond the bound comes back inf
        return tree.query(np.concatenate([X, (ids * far)[:, None]], 1), distance_upper_bound=bound)

    def residual(d):
        return np.bincount(cid, np.minimum(d, 1.0), k) / np.maximum(np.bincount(cid, minlength=k), 1)

    d0, _ = nearest(P, cid, 1.0)
    before = residual(d0)
    T = np.tile(np.eye(4), (k, 1, 1))
    active = before > static_residual
    wq = np.maximum(np.bincount(q_cid, minlength=k), 1)
    shift = np.stack([np.bincount(q_cid, Q[:, j], k) / wq - np.bincount(cid, P[:, j], k)
                      / np.maximum(np.bincount(cid, minlength=k), 1) for j in range(2)], 1)
    T[active, :2, 3] = shift[active]
    for _ in range(iterations):
        rows = np.flatnonzero(active[cid])
        if rows.size == 0:
            break
        Pm = _apply_each(T, P[rows], cid[rows])
        bound = max(max_distance, 1e-3)
        d, j = nearest(Pm, cid[rows], bound)
        keep = d < bound
        n_keep = np.bincount(cid[rows][keep], minlength=k)
        active &= n_keep >= 3
        sel = keep & active[cid[rows]]
        T_step = _kabsch_2d(Pm[sel], Q[j[sel]], cid[rows][sel], k)
        T[active] = T_step[active] @ T[active]
        active &= np.linalg.norm(T_step[:, :3, 3], axis=1) >= 1e-3
    d1, _ = nearest(_apply_each(T, P, cid), cid, 1.0)
    after = np.where(before > static_residual, residual(d1), before)
    return T, before, after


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
    comp_all = np.where(inside, comp[ix, iy], 0)  # the cluster under each point, ground included
    label = np.where(keep, comp_all, 0)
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
    # the candidates' points, grouped by cluster (numbered 0..k-1 in label order)
    number = np.full(n_comp + 1, -1, np.int64)
    number[candidates] = np.arange(candidates.size)
    ip = np.flatnonzero(ok[lab_prev])
    ip = ip[np.argsort(lab_prev[ip], kind="stable")]
    ic = np.flatnonzero(ok[lab_cur])
    T, before, after = fit_cluster_motions(prev_xyz[ip], number[lab_prev[ip]], cur_xyz[ic],
                                           number[lab_cur[ic]], candidates.size)
    k = candidates.size
    p_cid = number[lab_prev[ip]]
    centre = np.stack([np.bincount(p_cid, prev_xyz[ip, j], k) for j in range(3)], 1) \
        / np.maximum(np.bincount(p_cid, minlength=k), 1)[:, None]
    moved_centre = np.einsum("kij,kj->ki", T[:, :3, :3], centre) + T[:, :3, 3]
    shift = np.linalg.norm(moved_centre[:, :2] - centre[:, :2], axis=1)
    moving = (shift >= min_shift) & (after < improvement * before)
    if not moving.any():
        return out, info
    # move every previous point over a moving cluster's cells, its low (ground-level) points too
    cl_prev = number[comp_all[:n_prev]]
    pts = np.flatnonzero((cl_prev >= 0) & moving[np.maximum(cl_prev, 0)])
    out[pts] = _apply_each(T, prev_xyz[pts], cl_prev[pts])
    order = np.argsort(cl_prev[pts], kind="stable")
    bounds = np.searchsorted(cl_prev[pts][order], np.flatnonzero(moving), side="left")
    ends = np.searchsorted(cl_prev[pts][order], np.flatnonzero(moving), side="right")
    for c, a, b in zip(np.flatnonzero(moving), bounds, ends):
        info.moved.append((pts[order[a:b]], T[c]))
    return out, info
