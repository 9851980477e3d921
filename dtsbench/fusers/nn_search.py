"""Exact nearest neighbour within a gate between two LiDAR clouds in O(N): a spherical grid, in numba.

Long because: one search whose cached numba kernels inline into one another; numba's cache does
not see a change to a kernel in another file, so split up, an edit would leave stale callers.

``nearest_within(prev, cur, gate)``: for every ``cur`` point the nearest ``prev`` point at distance
<= ``gate`` (one frame, the sensor at the origin), or -1, ties to the lowest index: the prev points
counting-sorted into a grid of directions, searched a block of 16 cur points at a time with proven
lower bounds from the widened cell edges (docs/fusers.md, "How it searches"); points nearer than
``NEAR_GATES`` gates by brute force.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba import prange

ANGLE_MARGIN = 5e-5
"""Radians by which every cell edge is widened in the bounds: more than the 1.2e-5 rad error of the
polynomial arctangent that bins the points (Abramowitz & Stegun 4.4.49)."""

NEAR_GATES = 4.0
"""Points closer to the sensor than this many gates are matched by brute force."""

BRUTE_LIMIT = 20_000_000
"""Most near pairs (current x previous points) checked by brute force; beyond, a cKDTree."""

_PI = math.pi
_HALF_PI = 0.5 * math.pi


def _atan2(y, x):
    """atan2(y, x) in float64 within 1.2e-5 rad (a degree-9 odd polynomial on [0, 1])."""
    ax, ay = abs(x), abs(y)
    mx = max(ax, ay)
    if mx == 0.0:
        return 0.0
    a = min(ax, ay) / mx
    s = a * a
    r = a * (0.9998660 + s * (-0.3302995 + s * (0.1801410 + s * (-0.0851330 + s * 0.0208351))))
    if ay > ax:
        r = _HALF_PI - r
    if x < 0.0:
        r = _PI - r
    if y < 0.0:
        r = -r
    return r


_atan2_jit = nb.njit(cache=True, nogil=True, inline="always")(_atan2)


@nb.njit(cache=True, nogil=True)
def _transform(points, T, out):
    """out[:, k] = (T[:3, :3] @ p + T[:3, 3])[k] for every row p of points[:, :3], in float32
    (the same rounding as numpy's column-wise float32 expression)."""
    r00, r01, r02, t0 = np.float32(T[0, 0]), np.float32(T[0, 1]), np.float32(T[0, 2]), np.float32(T[0, 3])
    r10, r11, r12, t1 = np.float32(T[1, 0]), np.float32(T[1, 1]), np.float32(T[1, 2]), np.float32(T[1, 3])
    r20, r21, r22, t2 = np.float32(T[2, 0]), np.float32(T[2, 1]), np.float32(T[2, 2]), np.float32(T[2, 3])
    for i in range(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        out[0, i] = r00 * x + r01 * y + r02 * z + t0
        out[1, i] = r10 * x + r11 * y + r12 * z + t1
        out[2, i] = r20 * x + r21 * y + r22 * z + t2


def transform_points(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(3, N) float32: the x, y, z rows of ``points[:, :3]`` moved by the 4x4 ``T``."""
    points = kernel_input(points, np.float32)
    out = np.empty((3, points.shape[0]), np.float32)
    if points.shape[0]:
        _transform(points, np.ascontiguousarray(T, dtype=np.float64), out)
    return out


@nb.njit(cache=True, nogil=True, parallel=True)
def _build(px, py, pz, rows, cols, near, near_keep):
    """Bin the prev points: (start (rows*cols+1,), order, sx, sy, sz in cell order, el_lo, el_h,
    indices of the points with range < near_keep)."""
    n = px.shape[0]
    el, ci, rr = np.empty(n, np.float64), np.empty(n, np.int64), np.empty(n, np.float64)
    colscale = cols / (2.0 * _PI)
    for i in prange(n):  # branch-free, vectorised by LLVM
        x, y, z = np.float64(px[i]), np.float64(py[i]), np.float64(pz[i])
        rho = math.sqrt(x * x + y * y)
        rr[i] = math.sqrt(rho * rho + z * z)
        el[i] = _atan2_jit(z, rho)
        ci[i] = int((_atan2_jit(y, x) + _PI) * colscale)
    lo, hi, n_near = np.inf, -np.inf, 0
    for i in range(n):
        r = rr[i]
        if r >= near and r < np.inf:
            lo = min(lo, el[i])
            hi = max(hi, el[i])
        if r < near_keep:
            n_near += 1
    if lo > hi:
        lo, hi = -0.1, 0.1
    lo, hi = lo - 1e-4, hi + 1e-4
    h = (hi - lo) / rows
    inv_h = 1.0 / h
    ncell = rows * cols
    start = np.zeros(ncell + 1, np.int64)
    near_idx = np.empty(n_near, np.int64)
    k = 0
    for i in range(n):
        r = rr[i]
        if not r < np.inf:  # NaN or infinite: never matched
            ci[i] = -1
            continue
        if r < near_keep:
            near_idx[k] = i
            k += 1
        ri = min(max(int(math.floor((el[i] - lo) * inv_h)), 0), rows - 1)
        cc = min(max(ci[i], 0), cols)
        if cc == cols:
            cc = 0
        c = ri * cols + cc
        ci[i] = c
        start[c + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    m = start[ncell]
    order = np.empty(m, np.int64)
    sx, sy, sz = np.empty(m, np.float32), np.empty(m, np.float32), np.empty(m, np.float32)
    for i in range(n):
        c = ci[i]
        if c < 0:
            continue
        t = fill[c]
        fill[c] = t + 1
        order[t] = i
        sx[t], sy[t], sz[t] = px[i], py[i], pz[i]
    return start, order, sx, sy, sz, lo, h, near_idx


def _edge_tables(lo, h, rows, cols, margin):
    """sin/cos of the widened cell edges: rows' lower edges (minus margin) and upper edges (plus),
    columns' left edges (minus) and right edges (plus)."""
    e_lo, e_hi = lo + h * np.arange(rows) - margin, lo + h * np.arange(1, rows + 1) + margin
    a = -np.pi + (2 * np.pi / cols) * np.arange(cols + 1)
    a_lo, a_hi = a[:-1] - margin, a[1:] + margin
    return (np.sin(e_lo), np.cos(e_lo), np.sin(e_hi), np.cos(e_hi),
            np.sin(a_lo), np.cos(a_lo), np.sin(a_hi), np.cos(a_hi))


@nb.njit(cache=True, nogil=True, inline="always")
def _bound(s, c, reach):
    """Distance bound from the sine-form s = reach * sin(gap) and cosine-form c = reach * cos(gap)
    of an edge's angular gap: reach * sin(gap) up to 90 degrees, reach beyond, 0 if the gap is
    not positive."""
    if s <= 0.0:
        return 0.0
    if c < 0.0:
        return reach
    return s


@nb.njit(cache=True, nogil=True, inline="always")
def _asin_upper(s):
    """An upper bound of asin(s) for s in [0, 1) (chords of the convex asin), within 0.2% for
    s <= 0.1."""
    if s <= 0.1:
        return s * 1.0016742116155979  # asin(0.1) / 0.1
    if s <= 0.5:
        return s * 1.0471975511965979  # asin(0.5) / 0.5
    if s <= 0.8:
        return 0.5235987755982989 + (s - 0.5) * 3.0969564220233686  # chord 0.5 .. 0.8
    return 0.9272952180016123 + (s - 0.8) * 3.2175055439664220  # chord 0.8 .. 1


@nb.njit(cache=True, nogil=True, inline="always")
def _scan(a, b, x, y, z, sx, sy, sz, order, best, bi):
    """Best (squared distance, index) over the sorted points a..b-1, ties to the lowest index."""
    for t in range(a, b):
        dx, dy, dz = np.float64(sx[t]) - x, np.float64(sy[t]) - y, np.float64(sz[t]) - z
        d2 = dx * dx + dy * dy + dz * dz
        if d2 <= best:
            if d2 < best or bi < 0 or order[t] < bi:
                best, bi = d2, order[t]
    return best, bi


@nb.njit(cache=True, nogil=True, inline="always")
def _scan_cols(base, jlo, jhi, cols, start, x, y, z, sx, sy, sz, order, best, bi):
    """Scan columns jlo..jhi (any integers: taken round the 360 degrees) of the row at base."""
    if jhi < jlo:
        return best, bi
    if jhi - jlo + 1 >= cols:
        return _scan(start[base], start[base + cols], x, y, z, sx, sy, sz, order, best, bi)
    a = jlo % cols
    b = a + (jhi - jlo)
    if b >= cols:
        best, bi = _scan(start[base + a], start[base + cols], x, y, z, sx, sy, sz, order, best, bi)
        return _scan(start[base], start[base + b - cols + 1], x, y, z, sx, sy, sz, order, best, bi)
    return _scan(start[base + a], start[base + b + 1], x, y, z, sx, sy, sz, order, best, bi)


@nb.njit(cache=True, nogil=True, inline="always")
def _search_one(x, y, z, rho, r, iq, uq, jq, best, bi, seeded, R0, R1, C0, C1, start, order, sx, sy,
                sz, rows, cols, margin, rls, rlc, rus, ruc):
    """Exact search of one point from (best, bi): rows outwards while the row bound allows, in
    each the columns the current best allows. ``seeded``: best already covers the block's
    rectangle (rows R0..R1, columns C0..C1 in the unwrapped column numbers around jq: every
    cell there was scanned or provably holds nothing nearer), so those cells are skipped;
    otherwise the cells of rows iq - 1 .. iq + 1, columns jq - 1 .. jq + 1 are scanned first."""
    colscale = cols / (2.0 * _PI)
    tol = 1e-9 * (r + 1.0)
    if not seeded:
        for i in range(max(iq - 1, 0), min(iq + 1, rows - 1) + 1):
            best, bi = _scan_cols(i * cols, jq - 1, jq + 1, cols, start, x, y, z, sx, sy, sz, order, best, bi)
    d = math.sqrt(best)
    up = down = True
    for k in range(rows):
        for side in range(2):
            if k == 0:
                if side == 1:
                    continue
                i = iq
            elif side == 0:
                if not up:
                    continue
                i = iq + k
                if i >= rows:
                    up = False
                    continue
                if _bound(rls[i] * rho - rlc[i] * z, rlc[i] * rho + rls[i] * z, r) - tol > d:
                    up = False
                    continue
            else:
                if not down:
                    continue
                i = iq - k
                if i < 0:
                    down = False
                    continue
                if _bound(ruc[i] * z - rus[i] * rho, ruc[i] * rho + rus[i] * z, r) - tol > d:
                    down = False
                    continue
            sn = (d + tol) / rho if rho > 0.0 else 2.0
            if sn >= 0.95:
                jlo = jq - cols // 2
                jhi = jlo + cols - 1
            else:
                w = (_asin_upper(sn) + margin) * colscale
                jlo, jhi = int(math.floor(uq - w)), int(math.floor(uq + w))
            if seeded and R0 <= i <= R1:
                # the rectangle's columns of this row are in best already: scan what lies
                # beside them (a window round the whole circle ends where the rectangle starts)
                if C1 - C0 + 1 < cols:
                    if jhi - jlo + 1 >= cols:
                        jlo, jhi = C1 + 1, C0 - 1 + cols
                    if jlo < C0:
                        best, bi = _scan_cols(i * cols, jlo, min(jhi, C0 - 1), cols, start, x, y, z,
                                              sx, sy, sz, order, best, bi)
                    if jhi > C1:
                        best, bi = _scan_cols(i * cols, max(jlo, C1 + 1), jhi, cols, start, x, y, z,
                                              sx, sy, sz, order, best, bi)
            elif not seeded and k <= 1 and jhi - jlo + 1 < cols:  # columns jq - 1 .. jq + 1 are in best already
                if jlo < jq - 1:
                    best, bi = _scan_cols(i * cols, jlo, jq - 2, cols, start, x, y, z, sx, sy, sz, order, best, bi)
                if jhi > jq + 1:
                    best, bi = _scan_cols(i * cols, jq + 2, jhi, cols, start, x, y, z, sx, sy, sz, order, best, bi)
            else:
                best, bi = _scan_cols(i * cols, jlo, jhi, cols, start, x, y, z, sx, sy, sz, order, best, bi)
            d = math.sqrt(best)
        if not (up or down):
            break
    return best, bi


_B = 16  # current points per block (one AVX-512 float32 vector)
_CPAD = 6  # columns searched beside a block's own
_RPAD = 3  # most rows searched above and below a block's own (each only if a point of the block needs it)
_SPAN = 40  # widest block (columns) searched as a block
_TASKS = 256  # parallel tasks (each takes every 256th block)


@nb.njit(cache=True, nogil=True, parallel=True)
def _query(cx, cy, cz, start, order, sx, sy, sz, lo, h, rows, cols, gate, near, margin,
           rls, rlc, rus, ruc, cls_, clc, cus, cuc, prove, match, dist2):
    """The grid search of every cur point (the module docstring); cur points nearer than ``near``
    get match -2 (left to the brute-force pass). Unless ``prove``, a point that found a
    match in its block's rectangle keeps it unproven (only points without one search on)."""
    n, gate2 = cx.shape[0], gate * gate
    g2f = np.float32(gate2 * (1.0 + 1e-5))
    colscale, inv_h = cols / (2.0 * _PI), 1.0 / h
    # per point: horizontal range, range, row, column coordinate (branch-free, vectorised)
    qrho, qr, qiq, qu = np.empty(n, np.float64), np.empty(n, np.float64), np.empty(n, np.int64), np.empty(n)
    for q in prange(n):
        x, y, z = np.float64(cx[q]), np.float64(cy[q]), np.float64(cz[q])
        rho = math.sqrt(x * x + y * y)
        qrho[q] = rho
        qr[q] = math.sqrt(rho * rho + z * z)
        e = (_atan2_jit(z, rho) - lo) * inv_h
        qiq[q] = min(max(int(e if e > -1.0 else -1.0), -1), rows)
        qu[q] = (_atan2_jit(y, x) + _PI) * colscale
    nblk = (n + _B - 1) // _B
    # tasks take every ntask-th block: the cost per block varies along a scan (near rings are
    # dearer), and interleaving spreads it evenly over the threads' static shares
    ntask = min(nblk, _TASKS)
    for task in prange(ntask):
        qx, qy, qz = np.empty(_B, np.float32), np.empty(_B, np.float32), np.empty(_B, np.float32)
        bd, bt, qj = np.empty(_B, np.float32), np.empty(_B, np.int64), np.empty(_B, np.int64)
        live = np.empty(_B, np.bool_)
        for blk in range(task, nblk, ntask):
            q0 = blk * _B
            nq = min(n, q0 + _B) - q0
            rmin, rmax, jmin, jmax = rows, -1, cols, -1
            for k in range(_B):
                qx[k] = qy[k] = qz[k] = np.float32(1e30)
                bd[k], bt[k], live[k] = g2f, -1, False
                if k >= nq:
                    continue
                q = q0 + k
                r = qr[q]
                match[q], dist2[q] = -1, np.inf
                if not r < np.inf:
                    continue
                if r < near:
                    match[q] = -2
                    continue
                live[k] = True
                iq = min(max(qiq[q], 0), rows - 1)
                qiq[q] = iq
                jq = min(int(qu[q]), cols - 1)
                qj[k] = jq
                qx[k], qy[k], qz[k] = cx[q], cy[q], cz[q]
                rmin, rmax, jmin, jmax = min(rmin, iq), max(rmax, iq), min(jmin, jq), max(jmax, jq)
            if rmax < 0:
                continue
            blockwise = rmax - rmin <= 2 and jmax - jmin <= _SPAN
            R0, R1 = max(rmin - _RPAD, 0), min(rmax + _RPAD, rows - 1)
            C0, C1 = jmin - _CPAD, jmax + _CPAD
            allcols = C1 - C0 + 1 >= cols
            jr = (C1 + 1) % cols  # first column right of the rectangle, last one left of it
            jl = (C0 - 1) % cols
            if blockwise:
                # the block's own rows, then rows outwards while some point's bound needs them
                for kk in range(_RPAD + 1):
                    for side in range(2):
                        if kk == 0:
                            if side == 1:
                                continue
                            i_a, i_b = rmin, rmax
                        else:
                            i_a = rmax + kk if side == 0 else rmin - kk
                            i_b = i_a
                            if i_a < 0 or i_a >= rows:
                                continue
                            need = False
                            for l in range(nq):
                                if not live[l]:
                                    continue
                                ql = q0 + l
                                zl, rl, rhol = np.float64(cz[ql]), qr[ql], qrho[ql]
                                if side == 0:
                                    rb = _bound(rls[i_a] * rhol - rlc[i_a] * zl, rlc[i_a] * rhol + rls[i_a] * zl, rl)
                                else:
                                    rb = _bound(ruc[i_a] * zl - rus[i_a] * rhol, ruc[i_a] * rhol + rus[i_a] * zl, rl)
                                if rb <= math.sqrt(np.float64(bd[l])) * (1.0 + 1e-5) + 1e-9 * (rl + 1.0):
                                    need = True
                                    break
                            if not need:
                                continue
                        for i in range(i_a, i_b + 1):
                            base = i * cols
                            if allcols:
                                _block_scan(start[base], start[base + cols], sx, sy, sz, qx, qy, qz, bd, bt)
                                continue
                            a = C0 % cols
                            b = a + (C1 - C0)
                            if b >= cols:
                                _block_scan(start[base + a], start[base + cols], sx, sy, sz, qx, qy, qz, bd, bt)
                                _block_scan(start[base], start[base + b - cols + 1], sx, sy, sz, qx, qy, qz, bd, bt)
                            else:
                                _block_scan(start[base + a], start[base + b + 1], sx, sy, sz, qx, qy, qz, bd, bt)
            for k in range(nq):
                if not live[k]:
                    continue
                q = q0 + k
                x, y, z = np.float64(cx[q]), np.float64(cy[q]), np.float64(cz[q])
                rho, r = qrho[q], qr[q]
                best, bi = gate2, -1
                t = bt[k]
                if t >= 0:
                    dx, dy, dz = np.float64(sx[t]) - x, np.float64(sy[t]) - y, np.float64(sz[t]) - z
                    d2 = dx * dx + dy * dy + dz * dz
                    if d2 <= gate2:
                        best, bi = d2, order[t]
                done = False
                if blockwise:
                    d = math.sqrt(best)
                    tol = 1e-9 * (r + 1.0)
                    done = True
                    if R1 < rows - 1:
                        i = R1 + 1
                        done = _bound(rls[i] * rho - rlc[i] * z, rlc[i] * rho + rls[i] * z, r) - tol > d
                    if done and R0 > 0:
                        i = R0 - 1
                        done = _bound(ruc[i] * z - rus[i] * rho, ruc[i] * rho + rus[i] * z, r) - tol > d
                    if done and not allcols:
                        done = _bound(cls_[jr] * x - clc[jr] * y, clc[jr] * x + cls_[jr] * y, rho) - tol > d
                        if done:
                            done = _bound(cuc[jl] * y - cus[jl] * x, cuc[jl] * x + cus[jl] * y, rho) - tol > d
                if not done and (prove or bi < 0):
                    best, bi = _search_one(x, y, z, rho, r, qiq[q], qu[q], qj[k], best, bi, blockwise,
                                           R0, R1, C0, C1, start, order, sx, sy, sz, rows, cols, margin,
                                           rls, rlc, rus, ruc)
                match[q], dist2[q] = bi, best if bi >= 0 else np.inf


@nb.njit(cache=True, nogil=True, inline="always")
def _block_scan(a, b, sx, sy, sz, qx, qy, qz, bd, bt):
    """For the sorted prev points a..b-1 and every lane k: keep the nearest in (bd, bt)."""
    for t in range(a, b):
        X, Y, Z = sx[t], sy[t], sz[t]
        for k in range(_B):
            dx, dy, dz = qx[k] - X, qy[k] - Y, qz[k] - Z
            d2 = dx * dx + dy * dy + dz * dz
            better = d2 < bd[k]
            bd[k] = d2 if better else bd[k]
            bt[k] = t if better else bt[k]


@nb.njit(cache=True, nogil=True, parallel=True)
def _brute(cx, cy, cz, qidx, px, py, pz, pidx, gate, match, dist2):
    """Nearest of the prev points ``pidx`` within the gate for the cur points ``qidx``."""
    gate2 = gate * gate
    for a in prange(qidx.shape[0]):
        q = qidx[a]
        x, y, z = np.float64(cx[q]), np.float64(cy[q]), np.float64(cz[q])
        best, bi = gate2, -1
        for b in range(pidx.shape[0]):
            p = pidx[b]
            dx, dy, dz = np.float64(px[p]) - x, np.float64(py[p]) - y, np.float64(pz[p]) - z
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < best or (d2 == best and (bi < 0 or p < bi)):
                best, bi = d2, p
        match[q], dist2[q] = bi, best if bi >= 0 else np.inf


def grid_shape(n: int) -> tuple[int, int]:
    """(rows, cols) of the direction grid for ``n`` previous points: about one point per cell,
    cells about 2.5 times as tall as wide in angle (64 x 2048 for a 120k-point KITTI scan)."""
    cols = min(int(2 ** round(math.log2(max(16.0, math.sqrt(max(n, 1) * 32.0))))), 8192)
    return int(min(256, max(2, round(n / cols)))), cols


def nearest_within(prev_xyz, cur_xyz, gate: float, *, exact: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """For each ``cur`` point its nearest ``prev`` point at distance <= ``gate``: ((N_cur,) int64
    index or -1, (N_cur,) float32 squared distance or inf) of ``prev_xyz`` and ``cur_xyz``, (N, 3)
    arrays or tuples of three (N,) float32 columns, on numba's threads. ``exact=False`` skips the
    proofs: a point keeps its block rectangle's nearest match (every -1 is still exact)."""
    (px, py, pz), (cx, cy, cz) = _columns(prev_xyz), _columns(cur_xyz)
    gate, n_cur = float(gate), cx.shape[0]
    match, dist2 = np.full(n_cur, -1, np.int64), np.full(n_cur, np.inf, np.float64)
    if px.shape[0] == 0 or n_cur == 0:
        return match, dist2.astype(np.float32)
    rows, cols = grid_shape(px.shape[0])
    near = NEAR_GATES * gate
    keep = near + gate + 1e-6 * (near + gate) + 1e-9
    start, order, sx, sy, sz, lo, h, near_p = _build(px, py, pz, rows, cols, near, keep)
    tables = _edge_tables(lo, h, rows, cols, ANGLE_MARGIN)
    _query(cx, cy, cz, start, order, sx, sy, sz, lo, h, rows, cols, gate, near, ANGLE_MARGIN, *tables,
          bool(exact), match, dist2)
    near_q = np.flatnonzero(match == -2)
    if near_q.size:
        if near_q.size * near_p.size <= BRUTE_LIMIT:
            _brute(cx, cy, cz, near_q, px, py, pz, near_p, gate, match, dist2)
        else:
            m, dist2[near_q] = kdtree_within(np.stack([px[near_p], py[near_p], pz[near_p]], 1),
                                             np.stack([cx[near_q], cy[near_q], cz[near_q]], 1), gate)
            match[near_q] = np.append(near_p, -1)[m]  # m = -1 (no match) takes the appended -1
    return match, dist2.astype(np.float32)


def kdtree_within(prev_xyz: np.ndarray, cur_xyz: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray]:
    """``nearest_within`` by scipy's cKDTree (the reference): (N_cur,) int64 index or -1, float32
    squared distance or inf."""
    from scipy.spatial import cKDTree
    n_cur = cur_xyz.shape[0]
    if prev_xyz.shape[0] == 0 or n_cur == 0:
        return np.full(n_cur, -1, np.int64), np.full(n_cur, np.inf, np.float32)
    # cKDTree keeps distances strictly below the bound: nudge it so that exactly the gate matches
    d, i = cKDTree(prev_xyz).query(cur_xyz, distance_upper_bound=np.nextafter(gate, np.inf))
    ok = np.isfinite(d) & (d <= gate)
    return np.where(ok, i, -1).astype(np.int64), np.where(ok, d * d, np.inf).astype(np.float32)


def _columns(xyz):
    if not isinstance(xyz, tuple):
        xyz = np.asarray(xyz)
        if xyz.ndim != 2 or xyz.shape[1] < 3:
            raise ValueError(f"expected (N, 3) points, got shape {xyz.shape}")
        xyz = (xyz[:, 0], xyz[:, 1], xyz[:, 2])
    return tuple(kernel_input(c, np.float32) for c in xyz)


def kernel_input(a, dtype) -> np.ndarray:
    """``a`` as a C-contiguous, read-only array of ``dtype`` (a view where it already is one): numba
    compiles a kernel once per array type, and writable, read-only and strided arrays are three
    types, so a kernel's read-only inputs always come in this one form (one compile, one cache entry)."""
    a = np.ascontiguousarray(a, dtype=dtype).view()
    a.flags.writeable = False
    return a
