"""Exact nearest neighbour within a gate between two LiDAR clouds in O(N): a spherical grid, in numba.

Long because: one search whose numba kernels inline into one another and are cached
(``cache=True``), and numba's cache does not see a change to a kernel defined in another file,
so split across modules an edited kernel would leave its callers' stale compiled code behind.

``nearest_within(prev, cur, gate)`` finds, for every ``cur`` point, the nearest ``prev`` point
(Euclidean, 3D) at distance <= ``gate``, or -1. Both clouds are in one frame, the sensor at the
origin. The search:

1. The ``prev`` points are binned into a grid over directions, rows by elevation (uniform over
   the elevations of the points beyond ``near``; points above or below fall in the edge rows,
   which then reach the poles) and columns by azimuth over 360 degrees, and counting-sorted into
   CSR arrays (cell start offsets, point indices, coordinates in cell order).
2. Each ``cur`` point q, at range r and horizontal range rho, visits the rows outwards from its
   own, and in each row the columns outwards from its own (wrapping round 360 degrees), keeping
   the best squared distance found. A direction stops as soon as a lower bound on the distance
   to every point farther out exceeds min(best, gate): for a row at elevation gap e from q,
   r * sin(e) (r beyond 90 degrees), since the elevation difference bounds the angle between
   two directions from below; for a column at azimuth gap a, rho * sin(a) (rho beyond 90
   degrees), the distance from q's horizontal projection to the wedge outside the gap. Both are
   evaluated with the angle-difference identities from the cell edges' precomputed sines and
   cosines (no trigonometry per cell) and with the edges widened by ``ANGLE_MARGIN``, more than
   the error of the polynomial arctangent that bins the points. So the result is the exact
   nearest neighbour within the gate; ties go to the lowest index.
   To make this fast, blocks of 16 consecutive cur points (neighbours in a LiDAR scan's order)
   are first compared in float32, 16 lanes at a time, with every prev point of a rectangle of
   cells around the block (its rows +- up to 3, each outer row only if a point's row bound
   needs it; its columns +- 6); a point whose best then provably beats every cell outside the
   rectangle (the same bounds, at the rectangle's edges) is done, and only the others (about
   8% of a KITTI scan) run the per-point search above, seeded with the block's best and
   skipping the rectangle's cells (already searched). A
   float32 winner is re-measured in float64 against the gate; a float32 near-tie can pick a
   point at the same distance to ~1e-7 relative.
3. Points with r < ``near`` (default 4 gates), for which an angular bound says little, are
   matched by brute force against the prev points with range < near + gate (the triangle
   inequality: nothing else can be within the gate), or, if there are very many of both, by a
   scipy cKDTree on those.

A LiDAR scan puts about one point in each cell of a grid sized to its point count, and a
point's nearest previous point is usually a few cells away, so the work is O(N). Compiled with
``numba.njit(cache=True)``: the first call in a fresh environment compiles (seconds, see
``scripts/bench_association.py``), later processes load the cache.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba import prange

ANGLE_MARGIN = 5e-5
"""Radians by which every cell edge is widened in the bounds. The polynomial arctangent
(Abramowitz & Stegun 4.4.49) that bins the points is within 1.2e-5 rad of the true angle
(``tests/test_association.py`` checks it)."""

NEAR_GATES = 4.0
"""Points closer to the sensor than this many gates are matched by brute force (step 3)."""

BRUTE_LIMIT = 20_000_000
"""Most near pairs (near current points x candidate previous points) checked by brute force;
beyond that a cKDTree handles the near points."""

_PI = math.pi
_HALF_PI = 0.5 * math.pi


def _atan2(y, x):
    """atan2(y, x) in float64 within 1.2e-5 rad (a degree-9 odd polynomial on [0, 1])."""
    ax = abs(x)
    ay = abs(y)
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
        x = points[i, 0]
        y = points[i, 1]
        z = points[i, 2]
        out[0, i] = r00 * x + r01 * y + r02 * z + t0
        out[1, i] = r10 * x + r11 * y + r12 * z + t1
        out[2, i] = r20 * x + r21 * y + r22 * z + t2


def transform_points(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(3, N) float32: the x, y, z rows of ``points[:, :3]`` moved by the 4x4 ``T``."""
    points = np.asarray(points)
    if points.dtype != np.float32:
        points = points.astype(np.float32)
    out = np.empty((3, points.shape[0]), np.float32)
    if points.shape[0]:
        _transform(points, np.ascontiguousarray(T, dtype=np.float64), out)
    return out


def _build(px, py, pz, rows, cols, near, near_keep):
    """Bin the prev points: (start (rows*cols+1,), order, sx, sy, sz in cell order, el_lo, el_h,
    indices of the points with range < near_keep)."""
    n = px.shape[0]
    el = np.empty(n, np.float64)
    ci = np.empty(n, np.int64)
    rr = np.empty(n, np.float64)
    colscale = cols / (2.0 * _PI)
    for i in prange(n):  # branch-free, vectorised by LLVM
        x = np.float64(px[i])
        y = np.float64(py[i])
        z = np.float64(pz[i])
        rho = math.sqrt(x * x + y * y)
        rr[i] = math.sqrt(rho * rho + z * z)
        el[i] = _atan2_jit(z, rho)
        ci[i] = int((_atan2_jit(y, x) + _PI) * colscale)
    lo = np.inf
    hi = -np.inf
    n_near = 0
    for i in range(n):
        r = rr[i]
        if r >= near and r < np.inf:
            lo = min(lo, el[i])
            hi = max(hi, el[i])
        if r < near_keep:
            n_near += 1
    if lo > hi:
        lo, hi = -0.1, 0.1
    lo -= 1e-4
    hi += 1e-4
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
    sx = np.empty(m, np.float32)
    sy = np.empty(m, np.float32)
    sz = np.empty(m, np.float32)
    for i in range(n):
        c = ci[i]
        if c < 0:
            continue
        t = fill[c]
        fill[c] = t + 1
        order[t] = i
        sx[t] = px[i]
        sy[t] = py[i]
        sz[t] = pz[i]
    return start, order, sx, sy, sz, lo, h, near_idx


_build_serial = nb.njit(cache=True, nogil=True)(_build)
_build_parallel = nb.njit(cache=True, nogil=True, parallel=True)(_build)


def _edge_tables(lo, h, rows, cols, margin):
    """sin/cos of the widened cell edges: rows' lower edges (minus margin) and upper edges (plus),
    columns' left edges (minus) and right edges (plus)."""
    e_lo = lo + h * np.arange(rows) - margin
    e_hi = lo + h * np.arange(1, rows + 1) + margin
    a = -np.pi + (2 * np.pi / cols) * np.arange(cols + 1)
    a_lo = a[:-1] - margin
    a_hi = a[1:] + margin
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


_asin_upper_jit = nb.njit(cache=True, nogil=True, inline="always")(_asin_upper)


@nb.njit(cache=True, nogil=True, inline="always")
def _scan(a, b, x, y, z, sx, sy, sz, order, best, bi):
    """Best (squared distance, index) over the sorted points a..b-1, ties to the lowest index."""
    for t in range(a, b):
        dx = np.float64(sx[t]) - x
        dy = np.float64(sy[t]) - y
        dz = np.float64(sz[t]) - z
        d2 = dx * dx + dy * dy + dz * dz
        if d2 <= best:
            if d2 < best or bi < 0 or order[t] < bi:
                best = d2
                bi = order[t]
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
    up = True
    down = True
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
                w = (_asin_upper_jit(sn) + margin) * colscale
                jlo = int(math.floor(uq - w))
                jhi = int(math.floor(uq + w))
            if seeded and R0 <= i <= R1:
                # the rectangle's columns of this row are in best already: scan what lies
                # beside them (a window round the whole circle ends where the rectangle starts)
                if C1 - C0 + 1 < cols:
                    if jhi - jlo + 1 >= cols:
                        jlo = C1 + 1
                        jhi = C0 - 1 + cols
                    if jlo < C0:
                        best, bi = _scan_cols(i * cols, jlo, min(jhi, C0 - 1), cols, start, x, y, z,
                                              sx, sy, sz, order, best, bi)
                    if jhi > C1:
                        best, bi = _scan_cols(i * cols, max(jlo, C1 + 1), jhi, cols, start, x, y, z,
                                              sx, sy, sz, order, best, bi)
            elif not seeded and k <= 1 and jhi - jlo + 1 < cols:  # columns jq - 1 .. jq + 1 are in best already
                if jlo < jq - 1:
                    best, bi = _scan_cols(i * cols, jlo, jq - 2, cols, start, x, y, z, sx, sy, sz,
                                          order, best, bi)
                if jhi > jq + 1:
                    best, bi = _scan_cols(i * cols, jq + 2, jhi, cols, start, x, y, z, sx, sy, sz,
                                          order, best, bi)
            else:
                best, bi = _scan_cols(i * cols, jlo, jhi, cols, start, x, y, z, sx, sy, sz,
                                      order, best, bi)
            d = math.sqrt(best)
        if not (up or down):
            break
    return best, bi


_B = 16  # current points per block (one AVX-512 float32 vector)
_CPAD = 6  # columns searched beside a block's own
_RPAD = 3  # most rows searched above and below a block's own (each only if a point of the block needs it)
_SPAN = 40  # widest block (columns) searched as a block
_TASKS = 256  # parallel tasks (each takes every 256th block)


def _query(cx, cy, cz, start, order, sx, sy, sz, lo, h, rows, cols, gate, near, margin,
           rls, rlc, rus, ruc, cls_, clc, cus, cuc, prove, match, dist2):
    """Search of every cur point (see the module docstring); cur points nearer than ``near``
    get match -2 (left to the brute-force pass).

    Blocks of 16 consecutive cur points (neighbours in a LiDAR scan's order) are first compared,
    in float32 and 16 lanes at a time, with every prev point of the rows and columns around the
    block; a point whose best then provably beats everything outside that rectangle is done,
    the others continue with the exact per-point search (``_search_one``). Unless ``prove``, a
    point that found a match in the rectangle keeps it unproven (only points without one search
    on, so an "unmatched" answer stays exact)."""
    n = cx.shape[0]
    gate2 = gate * gate
    g2f = np.float32(gate2 * (1.0 + 1e-5))
    colscale = cols / (2.0 * _PI)
    inv_h = 1.0 / h
    # per point: horizontal range, range, row, column coordinate (branch-free, vectorised)
    qrho = np.empty(n, np.float64)
    qr = np.empty(n, np.float64)
    qiq = np.empty(n, np.int64)
    qu = np.empty(n, np.float64)
    for q in prange(n):
        x = np.float64(cx[q])
        y = np.float64(cy[q])
        z = np.float64(cz[q])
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
        qx = np.empty(_B, np.float32)
        qy = np.empty(_B, np.float32)
        qz = np.empty(_B, np.float32)
        bd = np.empty(_B, np.float32)
        bt = np.empty(_B, np.int64)
        qj = np.empty(_B, np.int64)
        live = np.empty(_B, np.bool_)
        for blk in range(task, nblk, ntask):
            q0 = blk * _B
            nq = min(n, q0 + _B) - q0
            rmin = rows
            rmax = -1
            jmin = cols
            jmax = -1
            for k in range(_B):
                qx[k] = np.float32(1e30)
                qy[k] = np.float32(1e30)
                qz[k] = np.float32(1e30)
                bd[k] = g2f
                bt[k] = -1
                live[k] = False
                if k >= nq:
                    continue
                q = q0 + k
                r = qr[q]
                match[q] = -1
                dist2[q] = np.inf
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
                qx[k] = cx[q]
                qy[k] = cy[q]
                qz[k] = cz[q]
                rmin = min(rmin, iq)
                rmax = max(rmax, iq)
                jmin = min(jmin, jq)
                jmax = max(jmax, jq)
            if rmax < 0:
                continue
            blockwise = rmax - rmin <= 2 and jmax - jmin <= _SPAN
            R0 = max(rmin - _RPAD, 0)
            R1 = min(rmax + _RPAD, rows - 1)
            C0 = jmin - _CPAD
            C1 = jmax + _CPAD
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
                            i_a = rmin
                            i_b = rmax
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
                                zl = np.float64(cz[ql])
                                rl = qr[ql]
                                rhol = qrho[ql]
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
                x = np.float64(cx[q])
                y = np.float64(cy[q])
                z = np.float64(cz[q])
                rho = qrho[q]
                r = qr[q]
                best = gate2
                bi = -1
                t = bt[k]
                if t >= 0:
                    dx = np.float64(sx[t]) - x
                    dy = np.float64(sy[t]) - y
                    dz = np.float64(sz[t]) - z
                    d2 = dx * dx + dy * dy + dz * dz
                    if d2 <= gate2:
                        best = d2
                        bi = order[t]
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
                match[q] = bi
                dist2[q] = best if bi >= 0 else np.inf


@nb.njit(cache=True, nogil=True, inline="always")
def _block_scan(a, b, sx, sy, sz, qx, qy, qz, bd, bt):
    """For the sorted prev points a..b-1 and every lane k: keep the nearest in (bd, bt)."""
    for t in range(a, b):
        X = sx[t]
        Y = sy[t]
        Z = sz[t]
        for k in range(_B):
            dx = qx[k] - X
            dy = qy[k] - Y
            dz = qz[k] - Z
            d2 = dx * dx + dy * dy + dz * dz
            better = d2 < bd[k]
            bd[k] = d2 if better else bd[k]
            bt[k] = t if better else bt[k]


_query_serial = nb.njit(cache=True, nogil=True)(_query)
_query_parallel = nb.njit(cache=True, nogil=True, parallel=True)(_query)


def _brute(cx, cy, cz, qidx, px, py, pz, pidx, gate, match, dist2):
    """Nearest of the prev points ``pidx`` within the gate for the cur points ``qidx``."""
    gate2 = gate * gate
    for a in prange(qidx.shape[0]):
        q = qidx[a]
        x = np.float64(cx[q])
        y = np.float64(cy[q])
        z = np.float64(cz[q])
        best = gate2
        bi = -1
        for b in range(pidx.shape[0]):
            p = pidx[b]
            dx = np.float64(px[p]) - x
            dy = np.float64(py[p]) - y
            dz = np.float64(pz[p]) - z
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < best or (d2 == best and (bi < 0 or p < bi)):
                best = d2
                bi = p
        match[q] = bi
        dist2[q] = best if bi >= 0 else np.inf


_brute_serial = nb.njit(cache=True, nogil=True)(_brute)
_brute_parallel = nb.njit(cache=True, nogil=True, parallel=True)(_brute)


def grid_shape(n: int) -> tuple[int, int]:
    """(rows, cols) of the direction grid for ``n`` previous points: about one point per cell,
    cells about 2.5 times as tall as wide in angle (64 x 2048 for a 120k-point KITTI scan)."""
    cols = int(2 ** round(math.log2(max(16.0, math.sqrt(max(n, 1) * 32.0)))))
    cols = min(cols, 8192)
    rows = int(min(256, max(2, round(n / cols))))
    return rows, cols


def nearest_within(
    prev_xyz, cur_xyz, gate: float, *, grid: tuple[int, int] | None = None,
    parallel: bool = False, near: float | None = None, exact: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """For each ``cur`` point its nearest ``prev`` point at distance <= ``gate``: ((N_cur,) int64
    index or -1, (N_cur,) float32 squared distance or inf). ``prev_xyz`` and ``cur_xyz`` are each
    (N, 3) arrays or a tuple of three (N,) float32 columns, in one frame with the sensor at the
    origin. ``grid`` (rows, cols) defaults to ``grid_shape(len(prev))``; ``parallel`` runs the
    search on all numba threads; ``near`` (metres, default 4 gates) as in the module docstring.
    ``exact=False`` skips the proofs (step 2): a point keeps the nearest match of its block's
    rectangle even where a nearer one might lie outside it (on real KITTI pairs 99.7 % of points
    still get the exact answer, ``scripts/bench_association.py``); a point with no match in its
    rectangle still searches exactly, so every -1 is exact and every match lies within the gate."""
    px, py, pz = _columns(prev_xyz)
    cx, cy, cz = _columns(cur_xyz)
    gate = float(gate)
    n_cur = cx.shape[0]
    match = np.full(n_cur, -1, np.int64)
    dist2 = np.full(n_cur, np.inf, np.float64)
    if px.shape[0] == 0 or n_cur == 0:
        return match, dist2.astype(np.float32)
    rows, cols = grid_shape(px.shape[0]) if grid is None else (int(grid[0]), int(grid[1]))
    near = NEAR_GATES * gate if near is None else float(near)
    keep = near + gate + 1e-6 * (near + gate) + 1e-9
    build = _build_parallel if parallel else _build_serial
    start, order, sx, sy, sz, lo, h, near_p = build(px, py, pz, rows, cols, near, keep)
    tables = _edge_tables(lo, h, rows, cols, ANGLE_MARGIN)
    query = _query_parallel if parallel else _query_serial
    query(cx, cy, cz, start, order, sx, sy, sz, lo, h, rows, cols, gate, near, ANGLE_MARGIN, *tables,
          bool(exact), match, dist2)
    near_q = np.flatnonzero(match == -2)
    if near_q.size:
        if near_q.size * near_p.size <= BRUTE_LIMIT:
            brute = _brute_parallel if parallel else _brute_serial
            brute(cx, cy, cz, near_q, px, py, pz, near_p, gate, match, dist2)
        else:
            _near_kdtree(cx, cy, cz, near_q, px, py, pz, near_p, gate, match, dist2)
    return match, dist2.astype(np.float32)


def _near_kdtree(cx, cy, cz, qidx, px, py, pz, pidx, gate, match, dist2):
    from scipy.spatial import cKDTree

    match[qidx] = -1
    if pidx.size == 0:
        return
    tree = cKDTree(np.stack([px[pidx], py[pidx], pz[pidx]], 1).astype(np.float64))
    d, i = tree.query(np.stack([cx[qidx], cy[qidx], cz[qidx]], 1).astype(np.float64),
                      distance_upper_bound=np.nextafter(gate, np.inf))
    ok = np.isfinite(d) & (d <= gate)
    match[qidx[ok]] = pidx[i[ok]]
    dist2[qidx[ok]] = d[ok] ** 2


def _columns(xyz):
    if isinstance(xyz, tuple):
        cols = xyz
    else:
        a = np.asarray(xyz)
        if a.ndim != 2 or a.shape[1] < 3:
            raise ValueError(f"expected (N, 3) points, got shape {a.shape}")
        cols = (a[:, 0], a[:, 1], a[:, 2])
    return tuple(np.ascontiguousarray(c, dtype=np.float32) for c in cols)
