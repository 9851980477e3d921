"""Per-object motion compensation: move each moving object of the previous scan to where it is now.

``compensate_objects`` drops the ground, clusters the non-ground points of both scans on a
bird's-eye occupancy grid (an object's two positions touch), fits a planar rigid motion by ICP to
every object-sized cluster at once (``_ClusterGrid``, closed-form Kabsch steps) and moves a
cluster's previous points where the fit explains it much better than no motion.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba as nb
import numpy as np
from numba import prange

from dtsbench.fusers.nn_search import kernel_input


@dataclass
class ObjectMotion:
    """What ``compensate_objects`` found: per moved cluster its previous-point indices and 4x4
    (``moved``); every moved previous point's index (``points``) and where it moves to (``xyz``,
    float64)."""

    moved: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    points: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    xyz: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))


MAX_HEIGHT = 50.0
"""Metres: a cluster taller than this is no moving object (and its grid would not fit in memory)."""

GRID_CELL = 0.3
"""Metres: cell size of the per-cluster grids that the ICP's nearest-neighbour searches use."""


@nb.njit(cache=True, nogil=True)
def _grid_build(Q, q_cid, k, cell):
    """Every cluster's current points counting-sorted into its own dense 3-D grid of ``cell``
    metres over its bounding box: (lo (k, 3), dims (k, 3), base (k,), start, order)."""
    n = Q.shape[0]
    lo, hi = np.full((k, 3), np.inf), np.full((k, 3), -np.inf)
    for i in range(n):
        c = q_cid[i]
        for a in range(3):
            v = Q[i, a]
            if v < lo[c, a]:
                lo[c, a] = v
            if v > hi[c, a]:
                hi[c, a] = v
    dims, base = np.zeros((k, 3), np.int64), np.zeros(k + 1, np.int64)
    for c in range(k):
        if lo[c, 0] <= hi[c, 0]:
            for a in range(3):
                dims[c, a] = int((hi[c, a] - lo[c, a]) / cell) + 1
        base[c + 1] = base[c] + dims[c, 0] * dims[c, 1] * dims[c, 2]
    key, start = np.empty(n, np.int64), np.zeros(base[k] + 1, np.int64)
    for i in range(n):
        c = q_cid[i]
        ix = min(int((Q[i, 0] - lo[c, 0]) / cell), dims[c, 0] - 1)
        iy = min(int((Q[i, 1] - lo[c, 1]) / cell), dims[c, 1] - 1)
        iz = min(int((Q[i, 2] - lo[c, 2]) / cell), dims[c, 2] - 1)
        key[i] = base[c] + (ix * dims[c, 1] + iy) * dims[c, 2] + iz
        start[key[i] + 1] += 1
    for t in range(base[k]):
        start[t + 1] += start[t]
    fill, order = start[:-1].copy(), np.empty(n, np.int64)
    for i in range(n):
        t = fill[key[i]]
        fill[key[i]] = t + 1
        order[t] = i
    return lo, dims, base, start, order


@nb.njit(cache=True, nogil=True, parallel=True)
def _grid_nearest(X, ids, seed, bound, Q, lo, dims, base, start, order, cell, dist, index):
    """For every row of X its nearest Q point of cluster ids[row] at distance < bound: the
    distance (inf if none) and the Q index (len(Q) if none), ties to the lowest index, starting
    from the candidate Q[seed[row]] of that cluster (none where seed[row] is len(Q)), over shells
    of cells (Chebyshev radius s) around the query's cell, clipped to the cluster's grid; after
    shell s every unvisited point is (s + m) * cell away or more, m the query's smallest distance
    to its own cell's faces (in cells), which ends the search. A cell (and a row or column of
    cells) whose box, widened by ``_SLACK``, lies farther than the best so far is not scanned."""
    n_q = Q.shape[0]
    for r in prange(X.shape[0]):
        c = ids[r]
        x, y, z = X[r, 0], X[r, 1], X[r, 2]
        best, bi, dist[r], index[r] = bound * bound, -1, np.inf, n_q
        j = seed[r]
        if j < n_q:
            dx, dy, dz = x - Q[j, 0], y - Q[j, 1], z - Q[j, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < best:
                best, bi = d2, j
        nx, ny, nz = dims[c, 0], dims[c, 1], dims[c, 2]
        if nx == 0 or not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            continue  # a cluster without points, or a query that is not a point
        u = min(max((x - lo[c, 0]) / cell, -1e9), 1e9)
        v = min(max((y - lo[c, 1]) / cell, -1e9), 1e9)
        w = min(max((z - lo[c, 2]) / cell, -1e9), 1e9)
        ix, iy, iz = int(math.floor(u)), int(math.floor(v)), int(math.floor(w))
        m = min(max(min(u - ix, 1.0 - (u - ix), v - iy, 1.0 - (v - iy), w - iz, 1.0 - (w - iz)), 0.0), 0.5)
        # beyond this shell radius no cell of the grid is left
        last = max(abs(ix) + nx, abs(iy) + ny, abs(iz) + nz)
        s = 0
        while True:
            for a in range(max(ix - s, 0), min(ix + s, nx - 1) + 1):
                ea = a == ix - s or a == ix + s
                ga = _gap(u, a) * cell
                ga2 = ga * ga
                if ga2 > best:
                    continue
                for b in range(max(iy - s, 0), min(iy + s, ny - 1) + 1):
                    gb = _gap(v, b) * cell
                    gab2 = ga2 + gb * gb
                    if gab2 > best:
                        continue
                    eb = ea or b == iy - s or b == iy + s
                    if eb:
                        z0, z1, step = max(iz - s, 0), min(iz + s, nz - 1), 1
                    else:  # only the top and bottom cells of this column lie on the shell
                        z0, z1, step = iz - s, iz + s, 2 * s
                    g = z0
                    while g <= z1:
                        if 0 <= g < nz:
                            gg = _gap(w, g) * cell
                            if gab2 + gg * gg <= best:
                                cc = base[c] + (a * ny + b) * nz + g
                                for t in range(start[cc], start[cc + 1]):
                                    j = order[t]
                                    dx, dy, dz = x - Q[j, 0], y - Q[j, 1], z - Q[j, 2]
                                    d2 = dx * dx + dy * dy + dz * dz
                                    if d2 < best or (d2 == best and bi >= 0 and j < bi):
                                        best, bi = d2, j
                        g += step
            reach = (s + m) * cell
            if reach >= bound or (bi >= 0 and reach * reach > best) or s >= last:
                break
            s += 1
        if bi >= 0:
            dist[r], index[r] = math.sqrt(best), bi


_SLACK = 1e-6
"""Cells: by how much a cell's box is widened in the pruning bound (a point binned by a rounded
division may lie a rounding error outside its cell)."""


@nb.njit(cache=True, nogil=True, inline="always")
def _gap(u, a):
    """Distance in cells from the coordinate u (in cells) to cell a's extent [a, a + 1], the cell
    widened by ``_SLACK`` on both sides (0 inside)."""
    return max(a - _SLACK - u, u - (a + 1.0 + _SLACK), 0.0)


class _ClusterGrid:
    """Nearest current point of the same cluster, exactly, from per-cluster dense grids."""

    def __init__(self, Q: np.ndarray, q_cid: np.ndarray, k: int, cell: float = GRID_CELL):
        self.Q, self.cell = kernel_input(Q, np.float64), float(cell)
        self.parts = _grid_build(self.Q, kernel_input(q_cid, np.int64), int(k), self.cell)

    def nearest(self, X: np.ndarray, ids: np.ndarray, bound: float,
                seed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(distance, index) like ``cKDTree.query(..., distance_upper_bound=bound)`` on each
        query's own cluster: a distance below ``bound`` or inf, the index or len(Q). ``seed``: per
        query a Q index of its cluster likely near (an earlier answer; len(Q) for none), which
        only speeds the search up."""
        X = kernel_input(X, np.float64)
        dist, index = np.empty(X.shape[0], np.float64), np.empty(X.shape[0], np.int64)
        if seed is None:
            seed = np.full(X.shape[0], self.Q.shape[0], np.int64)
        if X.shape[0]:
            _grid_nearest(X, kernel_input(ids, np.int64), kernel_input(seed, np.int64), float(bound), self.Q,
                          *self.parts, self.cell, dist, index)
        return dist, index


@nb.njit(cache=True, nogil=True)
def _bev_cells(prev, cur, extent, cell, clearance):
    """The rows of ``prev`` then ``cur`` (float32, x y z first) on the bird's-eye grid of ``cell``
    metres over |x|, |y| < ``extent``: each point's cell (ix, iy; -1 outside the grid), whether
    it is kept (inside and not ground: not below its 2 m cell's lowest z plus ``clearance``, in
    float32; 2 m cells over 100 m) and the (n, n) occupancy of the kept points."""
    m, n = prev.shape[0] + cur.shape[0], int(math.ceil(2 * extent / cell))
    gkey, low = np.empty(m, np.int64), np.full(100 * 100, np.inf, np.float32)
    ix, iy, keep = np.full(m, -1, np.int64), np.full(m, -1, np.int64), np.zeros(m, np.bool_)
    occ = np.zeros((n, n), np.bool_)
    parts = ((prev, 0), (cur, prev.shape[0]))
    for xyz, at in parts:   # each point's ground cell and cell, each ground cell's lowest z
        for i in range(xyz.shape[0]):
            x, y, z = np.float64(xyz[i, 0]), np.float64(xyz[i, 1]), np.float32(xyz[i, 2])
            gx, gy = min(max(int((x + 100.0) / 2.0), 0), 99), min(max(int((y + 100.0) / 2.0), 0), 99)
            gkey[at + i] = t = gx * 100 + gy
            if z < low[t]:
                low[t] = z
            if abs(x) < extent and abs(y) < extent:
                ix[at + i], iy[at + i] = min(int((x + extent) / cell), n - 1), min(int((y + extent) / cell), n - 1)
    c32 = np.float32(clearance)
    for xyz, at in parts:
        for i in range(xyz.shape[0]):
            j = at + i
            if ix[j] >= 0 and not np.float64(xyz[i, 2]) < low[gkey[j]] + c32:
                keep[j] = True
                occ[ix[j], iy[j]] = True
    return ix, iy, keep, occ


@nb.njit(cache=True, nogil=True)
def _cluster_stats(ix, iy, keep, comp, n_comp, n_prev, prev, cur):
    """Per point its cluster (``comp``'s label of its cell, 0 outside the grid; ground included)
    and, per cluster 0..n_comp over the kept points: the previous and current point counts, the
    lowest and highest z and the widest side of its cells' bounding box (in cells)."""
    m, n = ix.shape[0], comp.shape[1]
    under = np.zeros(m, np.int64)
    cnt_prev, cnt_cur = np.zeros(n_comp + 1, np.int64), np.zeros(n_comp + 1, np.int64)
    zlo, zhi = np.full(n_comp + 1, np.inf), np.full(n_comp + 1, -np.inf)
    box = np.empty((n_comp + 1, 4), np.int64)
    box[:, 0], box[:, 1], box[:, 2], box[:, 3] = n, -1, n, -1
    for i in range(m):
        a, b = ix[i], iy[i]
        if a < 0:
            continue
        c = under[i] = comp[a, b]
        if not keep[i]:
            continue
        if i < n_prev:
            cnt_prev[c] += 1
            z = np.float64(prev[i, 2])
        else:
            cnt_cur[c] += 1
            z = np.float64(cur[i - n_prev, 2])
        zlo[c], zhi[c] = min(zlo[c], z), max(zhi[c], z)
        box[c, 0], box[c, 1] = min(box[c, 0], a), max(box[c, 1], a)
        box[c, 2], box[c, 3] = min(box[c, 2], b), max(box[c, 3], b)
    span = np.maximum(box[:, 1] - box[:, 0], box[:, 3] - box[:, 2]) + 1
    return under, cnt_prev, cnt_cur, zlo, zhi, span


@nb.njit(cache=True, nogil=True)
def _kabsch_2d(P, Q, cid, k):
    """(k, 4, 4) rigid motions (yaw about z, x/y/z shift), the one of cluster c minimising
    |R P + t - Q| over the paired rows of ``cid == c`` (identity where a cluster has none): in
    the plane Kabsch's rotation is yaw = atan2(H01 - H10, H00 + H11), H the cross-covariance."""
    cnt, cp, cq = np.zeros(k, np.int64), np.zeros((k, 3)), np.zeros((k, 3))
    for i in range(cid.shape[0]):
        c = cid[i]
        cnt[c] += 1
        for a in range(3):
            cp[c, a] += P[i, a]
            cq[c, a] += Q[i, a]
    for c in range(k):
        w = max(cnt[c], 1)
        for a in range(3):
            cp[c, a] /= w
            cq[c, a] /= w
    H = np.zeros((k, 4))
    for i in range(cid.shape[0]):
        c = cid[i]
        a0, a1 = P[i, 0] - cp[c, 0], P[i, 1] - cp[c, 1]
        b0, b1 = Q[i, 0] - cq[c, 0], Q[i, 1] - cq[c, 1]
        H[c, 0] += a0 * b0
        H[c, 1] += a0 * b1
        H[c, 2] += a1 * b0
        H[c, 3] += a1 * b1
    T = np.zeros((k, 4, 4))
    for c in range(k):
        for a in range(4):
            T[c, a, a] = 1.0
        if cnt[c] == 0:
            continue
        yaw = math.atan2(H[c, 1] - H[c, 2], H[c, 0] + H[c, 3])
        co, si = math.cos(yaw), math.sin(yaw)
        T[c, 0, 0], T[c, 0, 1], T[c, 1, 0], T[c, 1, 1] = co, -si, si, co
        T[c, 0, 3] = cq[c, 0] - (co * cp[c, 0] - si * cp[c, 1])
        T[c, 1, 3] = cq[c, 1] - (si * cp[c, 0] + co * cp[c, 1])
        T[c, 2, 3] = cq[c, 2] - cp[c, 2]
    return T


@nb.njit(cache=True, nogil=True)
def _apply_each(T, P, cid):
    """Row i of P moved by T[cid[i]] (T: (k, 4, 4))."""
    out = np.empty((P.shape[0], 3))
    for i in range(P.shape[0]):
        c = cid[i]
        x, y, z = P[i, 0], P[i, 1], P[i, 2]
        for a in range(3):
            out[i, a] = T[c, a, 0] * x + T[c, a, 1] * y + T[c, a, 2] * z + T[c, a, 3]
    return out


def fit_cluster_motions(P: np.ndarray, p_cid: np.ndarray, Q: np.ndarray, q_cid: np.ndarray,
                        k: int, iterations: int = 10, max_distance: float = 2.0,
                        static_residual: float = 0.05, max_points: int = 256,
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ICP of every cluster's previous points onto its current points, all at once (rows of P, Q in
    clusters ``p_cid`` / ``q_cid`` 0..k-1, each contiguous in P): ((k, 4, 4) motions, residual before,
    residual after), a residual being the mean distance to the cluster's nearest current point,
    truncated at 1 m. A cluster within ``static_residual`` unmoved is not fitted; at most ``max_points``
    evenly spaced points take part; each starts from its centroid shift and stops at a step < 1 mm."""
    cnt = np.bincount(p_cid, minlength=k)
    first = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    take = np.minimum(cnt, max_points)
    cid = np.repeat(np.arange(k), take)
    rank = np.arange(cid.size) - np.repeat(np.cumsum(take) - take, take)
    step = (cnt[cid] - 1) / np.maximum(take[cid] - 1, 1)
    P = P[first[cid] + (rank * step).astype(np.int64)]
    nearest = _ClusterGrid(Q, q_cid, k).nearest
    wp, wq = (np.maximum(np.bincount(c, minlength=k), 1) for c in (cid, q_cid))

    def residual(d):
        return np.bincount(cid, np.minimum(d, 1.0), k) / wp

    d, seed = nearest(P, cid, 1.0)  # seed: each row's last nearest point, where the next search starts
    before = residual(d)
    T = np.tile(np.eye(4), (k, 1, 1))
    active = before > static_residual
    shift = np.stack([np.bincount(q_cid, Q[:, j], k) / wq - np.bincount(cid, P[:, j], k) / wp for j in range(2)], 1)
    T[active, :2, 3] = shift[active]
    for _ in range(iterations):
        rows = np.flatnonzero(active[cid])
        if rows.size == 0:
            break
        Pm = _apply_each(T, P[rows], cid[rows])
        bound = max(max_distance, 1e-3)
        d, j = nearest(Pm, cid[rows], bound, seed[rows])
        seed[rows] = j
        keep = d < bound
        active &= np.bincount(cid[rows][keep], minlength=k) >= 3
        sel = keep & active[cid[rows]]
        T_step = _kabsch_2d(Pm[sel], Q[j[sel]], cid[rows][sel], k)
        T[active] = T_step[active] @ T[active]
        active &= np.linalg.norm(T_step[:, :3, 3], axis=1) >= 1e-3
    after = np.where(before > static_residual, residual(nearest(_apply_each(T, P, cid), cid, 1.0, seed)[0]),
                     before)
    return T, before, after


def compensate_objects(
    prev_xyz: np.ndarray, cur_xyz: np.ndarray, *, cell: float = 0.3, extent: float = 60.0,
    ground_clearance: float = 0.3, min_points: int = 10, max_extent: float = 8.0,
    min_shift: float = 0.2, improvement: float = 0.7,
) -> ObjectMotion:
    """What moved between the previous and the current scan, (N, 3+) arrays of x, y, z (taken as
    float32, as scans hold them) in the current sensor frame (the previous scan ego-compensated):
    each moving cluster's previous points and rigid motion, and where its points move to."""
    from scipy import ndimage
    prev, cur = kernel_input(prev_xyz, np.float32), kernel_input(cur_xyz, np.float32)
    info, n_prev = ObjectMotion(), prev.shape[0]
    if n_prev == 0 or cur.shape[0] == 0:
        return info
    ix, iy, keep, occ = _bev_cells(prev, cur, float(extent), float(cell), float(ground_clearance))
    comp, n_comp = ndimage.label(occ, structure=np.ones((3, 3), dtype=bool))
    if n_comp == 0:
        return info
    comp_all, cnt_prev, cnt_cur, zlo, zhi, span = _cluster_stats(ix, iy, keep, comp.astype(np.int64, copy=False),
                                                                  int(n_comp), n_prev, prev, cur)
    label = np.where(keep, comp_all, 0)
    lab_prev, lab_cur = label[:n_prev], label[n_prev:]
    ok = np.zeros(n_comp + 1, dtype=bool)   # nothing that moves is taller than MAX_HEIGHT
    ok[1:] = (cnt_prev[1:] >= min_points) & (cnt_cur[1:] >= min_points) & (span[1:] * cell <= max_extent) \
        & (zhi[1:] - zlo[1:] <= MAX_HEIGHT)
    candidates = np.flatnonzero(ok)
    if candidates.size == 0:
        return info
    # the candidates' points, grouped by cluster (numbered 0..k-1 in label order)
    number = np.full(n_comp + 1, -1, np.int64)
    number[candidates] = np.arange(candidates.size)
    ip = np.flatnonzero(ok[lab_prev])
    ip = ip[np.argsort(lab_prev[ip], kind="stable")]
    ic = np.flatnonzero(ok[lab_cur])
    k, p_cid, P = candidates.size, number[lab_prev[ip]], prev[ip, :3].astype(np.float64)
    T, before, after = fit_cluster_motions(P, p_cid, cur[ic, :3].astype(np.float64), number[lab_cur[ic]], k)
    centre = np.stack([np.bincount(p_cid, P[:, j], k) for j in range(3)], 1) \
        / np.maximum(np.bincount(p_cid, minlength=k), 1)[:, None]
    moved_centre = np.einsum("kij,kj->ki", T[:, :3, :3], centre) + T[:, :3, 3]
    shift = np.linalg.norm(moved_centre[:, :2] - centre[:, :2], axis=1)
    moving = (shift >= min_shift) & (after < improvement * before)
    if not moving.any():
        return info
    # move every previous point over a moving cluster's cells, its low (ground-level) points too
    cl_prev = number[comp_all[:n_prev]]
    pts = np.flatnonzero((cl_prev >= 0) & moving[np.maximum(cl_prev, 0)])
    info.points, info.xyz = pts, _apply_each(T, prev[pts, :3].astype(np.float64), cl_prev[pts])
    order = np.argsort(cl_prev[pts], kind="stable")
    movers = np.flatnonzero(moving)
    bounds, ends = (np.searchsorted(cl_prev[pts][order], movers, side=side) for side in ("left", "right"))
    info.moved = [(pts[order[a:b]], T[c]) for c, a, b in zip(movers, bounds, ends)]
    return info
