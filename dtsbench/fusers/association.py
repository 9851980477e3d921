"""Data association between consecutive scans: each current point's nearest previous point.

``associate(prev, cur)`` brings the previous scan's points into the current sensor frame with
the relative pose ``inv(cur.pose) @ prev.pose`` and matches every current point to its nearest
previous point (Euclidean, 3D) within ``gate`` metres; -1 where none is that close.

Four methods:

``"projection"`` (default, O(N), exact)
    The transformed previous scan is binned into a grid over directions seen from the current
    sensor (rows by elevation, columns by azimuth, about one point per cell); blocks of 16
    consecutive current points compare themselves with every previous point of a small
    rectangle of cells around them, and each point then proves that no cell outside the
    rectangle can hold a nearer point (a lower bound on the distance to every cell not yet
    searched), searching on outwards where the proof fails: the exact nearest neighbour within
    the gate, ties to the lowest index. Compiled with numba and run on numba's threads
    (``dtsbench.fusers.nn_search``); the first call in a fresh environment compiles (seconds;
    cached on disk).
``"fast"``
    The same search without the proofs: a point keeps its rectangle's nearest match. A match
    still lies within the gate and every "no match" is still exact (a point with nothing in its
    rectangle searches on); the match is the exact nearest neighbour for 99.7 % of the points
    of real KITTI scan pairs, for the others a previous point a little farther away. 10-25 %
    faster on one thread, about the same on this 2-core machine's two.
``"window"``
    The earlier, approximate numpy search: the previous scan written into a 64 x 2048 spherical
    grid (``layers`` points per cell) and each current point compared with a fixed ``window``
    (rows x columns, default 3 x 5) of cells around its own. It misses a nearest neighbour
    outside the window (13% of points on real KITTI scans at the 0.5 m gate, where near the
    sensor the gate spans dozens of columns); kept for comparison.
``"kdtree"``
    scipy's ``cKDTree`` on the previous scan, queried with the gate: the exact reference.

Every method matches a point at distance <= ``gate`` and none farther (``scripts/bench_association.py``
measures speed and agreement on real KITTI scans).

``Associator`` wraps this with state (the previous scan), pose estimation by ICP where the data
has no poses, and optional per-object motion compensation (``dtsbench.fusers.objects``).
"""
from __future__ import annotations

import numpy as np

from dtsbench.scan import Scan

DEFAULT_GATE = 0.5
"""Metres. A static point's nearest neighbour in the previous KITTI scan (real poses) lies within
0.21 m for 90% and 0.43 m for 99% of points; 0.5 m keeps those and stays below the ~1 m a car at
10 m/s moves between 10 Hz scans, so an uncompensated moving object is not matched to where it
was (see README "Bayes filter defaults")."""

GRID_ROWS = 64
GRID_COLS = 2048
DEFAULT_WINDOW = (3, 5)
DEFAULT_LAYERS = 2
METHODS = ("projection", "fast", "window", "kdtree")

PARALLEL = True
"""Run the compiled grid search on all numba threads (``numba.set_num_threads`` or the
environment variable NUMBA_NUM_THREADS choose how many)."""

_FAR = np.float32(1e6)  # coordinates of an empty cell: never within any gate
_CHUNK = 16384  # current points per pass of the window search


def relative_pose(prev: Scan, cur: Scan) -> np.ndarray:
    """4x4 transform taking points of ``prev``'s sensor frame into ``cur``'s sensor frame."""
    return np.linalg.inv(cur.pose) @ prev.pose


def transform(xyz: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x, y, z float32 columns of ``xyz`` (N, >=3) moved by the 4x4 ``T`` (one compiled pass;
    float32 arithmetic in the order of the numpy expression R @ p + t)."""
    from dtsbench.fusers.nn_search import transform_points

    out = transform_points(xyz, T)
    return out[0], out[1], out[2]


def _cells(x, y, z, rows: int, cols: int, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """Row and column of each point in the spherical grid: columns by azimuth over 360 degrees,
    rows by the tangent of the elevation z / hypot(x, y) over lo..hi (near-uniform in elevation
    over a LiDAR's field of view, and cheaper than an arctan)."""
    yaw = np.arctan2(y, x)
    c = ((np.float32(np.pi) - yaw) * np.float32(cols / (2 * np.pi))).astype(np.int64)
    c %= cols
    rho = x * x
    rho += y * y
    np.sqrt(rho, out=rho)
    np.maximum(rho, np.float32(1e-6), out=rho)
    tan = z / rho
    r = ((np.float32(hi) - tan) * np.float32(rows / max(hi - lo, 1e-6))).astype(np.int64)
    np.clip(r, 0, rows - 1, out=r)
    return r, c


def _tan_range(x, y, z) -> tuple[float, float]:
    tan = z / np.maximum(np.sqrt(x * x + y * y), np.float32(1e-6))
    return float(tan.min()) - 1e-3, float(tan.max()) + 1e-3


def _match_projection(
    px, py, pz, cx, cy, cz, gate: float, window=DEFAULT_WINDOW, layers: int = DEFAULT_LAYERS,
    rows: int = GRID_ROWS, cols: int = GRID_COLS, return_distance: bool = True,
) -> tuple[np.ndarray, np.ndarray | None]:
    """(match index or -1, squared distance or None) for each current point; see the module
    docstring."""
    n_cur = cx.shape[0]
    if px.shape[0] == 0 or n_cur == 0:
        return np.full(n_cur, -1, np.int64), np.full(n_cur, np.inf, np.float32)
    wr, wc = int(window[0]), int(window[1])
    hr, hc = wr // 2, wc // 2
    # Elevation range from the current scan (any sensor), slightly padded.
    lo, hi = _tan_range(cx, cy, cz)
    rp, cp = _cells(px, py, pz, rows, cols, lo, hi)
    rc, cc = _cells(cx, cy, cz, rows, cols, lo, hi)
    Wp = cols + 2 * max(hc, 2)  # padding >= 2: a displaced point (below) stays in its row
    pad = (Wp - cols) // 2
    Hp = rows + 2 * hr
    size = Hp * Wp
    flat_p = rp
    flat_p += hr
    flat_p *= Wp
    flat_p += cp
    flat_p += pad
    # Layered cells: layer k holds one of the points that no earlier layer kept; a point that
    # finds its cell taken first tries a free cell beside it in the same row (the window search
    # still sees it there), so few points need the next layer.
    owners = []
    remaining = None
    for _ in range(max(1, int(layers))):
        own = np.full(size, -1, np.int64)
        if remaining is None:
            idx, f = np.arange(px.shape[0]), flat_p
        else:
            idx, f = remaining, flat_p[remaining]
        own[f] = idx
        lost = own[f] != idx
        remaining = idx[lost]
        for shift in (1, -1, 2, -2):
            if remaining.size == 0:
                break
            f = flat_p[remaining] + shift
            free = own[f] < 0
            own[f[free]] = remaining[free]
            lost = np.ones(remaining.size, bool)
            lost[free] = own[f[free]] != remaining[free]
            remaining = remaining[lost]
        own2 = own.reshape(Hp, Wp)
        # the columns wrap around 360 degrees: fill the padding from the other side (a point
        # displaced into the padding moves to its wrapped place first)
        spill_r = own2[:, cols + pad :]
        spill_l = own2[:, :pad]
        for src, dst in ((spill_r, own2[:, pad : 2 * pad]), (spill_l, own2[:, cols : cols + pad])):
            move = (src >= 0) & (dst < 0)
            dst[move] = src[move]
        own2[:, :pad] = own2[:, cols : cols + pad]
        own2[:, cols + pad :] = own2[:, pad : 2 * pad]
        owners.append(own)
        if remaining.size == 0:
            break
    base = rc
    base += hr
    base *= Wp
    base += cc
    base += pad
    offsets = [dr * Wp + dc for dr in range(-hr, hr + 1) for dc in range(-hc, hc + 1)]
    n_cand = len(offsets) * len(owners)
    # Running minimum over candidates with the candidate's number packed into the low mantissa
    # bits of the (non-negative) float32 squared distance: an int32 minimum then yields both the
    # distance and which candidate gave it. The start value is the gate with those bits cleared,
    # so a winner is strictly inside the gate (it drops matches within a relative 2**-17 of it).
    bits = max(1, int(np.ceil(np.log2(n_cand + 1))))
    low = np.int32((1 << bits) - 1)
    mask = np.int32(~low)
    gate2 = np.float32(gate) ** 2
    start = np.array(gate2, np.float32).view(np.int32) & mask
    best = np.full(n_cur, start, np.int32)
    images = []
    for own in owners:
        valid = own >= 0
        idx = np.where(valid, own, 0)
        images.append(tuple(np.where(valid, a[idx], _FAR) for a in (px, py, pz)))
    # Chunks of current points small enough that every temporary stays in cache (about 1.5x
    # faster than whole-scan arrays), with preallocated buffers.
    chunk = min(_CHUNK, n_cur)
    q_buf = np.empty(chunk, np.int64)
    t_buf = np.empty(chunk, np.float32)
    d_buf = np.empty(chunk, np.float32)
    for lo_i in range(0, n_cur, chunk):
        hi_i = min(n_cur, lo_i + chunk)
        n = hi_i - lo_i
        b, x, y, z = base[lo_i:hi_i], cx[lo_i:hi_i], cy[lo_i:hi_i], cz[lo_i:hi_i]
        q, t, d2 = q_buf[:n], t_buf[:n], d_buf[:n]
        d2i = d2.view(np.int32)
        bst = best[lo_i:hi_i]
        k = 0
        for X, Y, Z in images:
            for off in offsets:
                np.add(b, off, out=q)
                X.take(q, out=t)
                t -= x
                np.multiply(t, t, out=d2)
                Y.take(q, out=t)
                t -= y
                t *= t
                d2 += t
                Z.take(q, out=t)
                t -= z
                t *= t
                d2 += t
                d2i &= mask
                d2i |= np.int32(k)
                np.minimum(bst, d2i, out=bst)
                k += 1
    # winner k -> (layer, offset) -> cell of the stacked owner images; a point without a winner
    # reads the sentinel -1 at the end
    own_all = np.concatenate(owners + [np.full(1, -1, np.int64)])
    cand_cell = np.array([li * size + off for li in range(len(owners)) for off in offsets], np.int64)
    found = best != start
    cand = np.where(found, best & low, 0)
    cell = base + cand_cell[cand]
    cell[~found] = own_all.size - 1
    match = own_all[cell]
    if not return_distance:
        return match, None
    sel = np.flatnonzero(match >= 0)
    m = match[sel]
    dist2 = np.full(n_cur, np.inf, np.float32)
    dist2[sel] = (px[m] - cx[sel]) ** 2 + (py[m] - cy[sel]) ** 2 + (pz[m] - cz[sel]) ** 2
    return match, dist2


def _match(px, py, pz, cur_points, gate, method, window, layers, return_distance):
    """(match, squared distance or None) of the current points against the moved previous
    columns px, py, pz with ``method``."""
    if method == "kdtree":
        return _match_kdtree(np.stack([px, py, pz], 1), np.asarray(cur_points)[:, :3], gate)
    cx, cy, cz = (np.ascontiguousarray(cur_points[:, k], dtype=np.float32) for k in range(3))
    if method in ("projection", "fast"):
        from dtsbench.fusers.nn_search import nearest_within

        return nearest_within((px, py, pz), (cx, cy, cz), gate, exact=method == "projection",
                              parallel=PARALLEL)
    return _match_projection(px, py, pz, cx, cy, cz, gate=gate, window=window, layers=layers,
                             return_distance=return_distance)


def _match_kdtree(prev_xyz: np.ndarray, cur_xyz: np.ndarray, gate: float):
    from scipy.spatial import cKDTree

    n_cur = cur_xyz.shape[0]
    if prev_xyz.shape[0] == 0 or n_cur == 0:
        return np.full(n_cur, -1, np.int64), np.full(n_cur, np.inf, np.float32)
    tree = cKDTree(prev_xyz)
    # cKDTree keeps distances strictly below the bound: nudge it so that exactly the gate matches
    d, i = tree.query(cur_xyz, distance_upper_bound=np.nextafter(gate, np.inf))
    ok = np.isfinite(d) & (d <= gate)
    match = np.where(ok, i, -1).astype(np.int64)
    return match, np.where(ok, d * d, np.inf).astype(np.float32)


def match_points(
    prev_xyz: np.ndarray, cur_xyz: np.ndarray, *, gate: float = DEFAULT_GATE,
    method: str = "projection", window=DEFAULT_WINDOW, layers: int = DEFAULT_LAYERS,
    return_distance: bool = False,
):
    """Nearest ``prev_xyz`` point (both (N, 3), already in one frame) of each ``cur_xyz`` point
    within ``gate``: (N_cur,) int64 indices, -1 where none; with ``return_distance`` also the
    squared distances (inf where unmatched)."""
    if method not in METHODS:
        raise ValueError(f"unknown association method {method!r}; choose from {', '.join(METHODS)}")
    if not gate > 0:
        raise ValueError(f"gate must be a positive distance in metres, got {gate!r}")
    prev_xyz = np.asarray(prev_xyz, np.float32)
    cur_xyz = np.asarray(cur_xyz, np.float32)
    px, py, pz = (np.ascontiguousarray(prev_xyz[:, k]) for k in range(3))
    match, d2 = _match(px, py, pz, cur_xyz, gate, method, window, layers, return_distance)
    return (match, d2) if return_distance else match


def associate(
    prev: Scan, cur: Scan, *, gate: float = DEFAULT_GATE, method: str = "projection",
    T: np.ndarray | None = None, window=DEFAULT_WINDOW, layers: int = DEFAULT_LAYERS,
    return_distance: bool = False,
):
    """(N_cur,) int64 index into ``prev``'s points of each current point's nearest previous point
    within ``gate`` metres (-1 where none), after moving ``prev`` into ``cur``'s frame with
    ``T`` (default: the relative pose ``inv(cur.pose) @ prev.pose``)."""
    if method not in METHODS:
        raise ValueError(f"unknown association method {method!r}; choose from {', '.join(METHODS)}")
    if not gate > 0:
        raise ValueError(f"gate must be a positive distance in metres, got {gate!r}")
    T = relative_pose(prev, cur) if T is None else np.asarray(T, np.float64)
    px, py, pz = transform(prev.points, T)
    match, d2 = _match(px, py, pz, cur.points, gate, method, window, layers, return_distance)
    return (match, d2) if return_distance else match


POSE_MODES = ("auto", "data", "icp")
MOTION_MODES = ("ego", "object")


class Associator:
    """Stateful association along a sequence: ``step(scan)`` matches ``scan`` to the scan given
    to the previous ``step`` and returns (N,) int64 indices into that scan's points (-1: no match;
    all -1 for the first scan after ``reset``).

    pose    "data": the scans' own poses; "icp": always estimate the relative pose by
            registration (``dtsbench.fusers.registration``); "auto" (default): the data's poses,
            unless both scans' poses are the identity (a reader without poses, such as the plain
            folder), then ICP — started from the previous estimate (constant velocity).
    motion  "ego" (default): the relative pose only; "object": also move each moving object of
            the previous scan by its own fitted rigid motion (``dtsbench.fusers.objects``).
    gate, method, window, layers: as for ``associate`` (window and layers: method "window" only).
    After each step, ``last_T`` is the relative pose used and ``last_objects`` what was moved.
    """

    def __init__(self, *, gate: float = DEFAULT_GATE, method: str = "projection",
                 pose: str = "auto", motion: str = "ego", window=DEFAULT_WINDOW,
                 layers: int = DEFAULT_LAYERS):
        gate = float(gate)
        if not gate > 0:
            raise ValueError(f"gate must be a positive distance in metres, got {gate!r}")
        if method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
        if pose not in POSE_MODES:
            raise ValueError(f"pose must be one of {', '.join(POSE_MODES)}, got {pose!r}")
        if motion not in MOTION_MODES:
            raise ValueError(f"motion must be one of {', '.join(MOTION_MODES)}, got {motion!r}")
        self.gate, self.method, self.pose, self.motion = gate, method, pose, motion
        self.window, self.layers = tuple(int(w) for w in window), int(layers)
        self.reset()

    def reset(self) -> None:
        self._prev: Scan | None = None
        self._velocity = np.eye(4)
        self.last_T: np.ndarray | None = None
        self.last_objects = None

    def relative_pose(self, prev: Scan, cur: Scan) -> np.ndarray:
        from dtsbench.fusers import registration

        use_icp = self.pose == "icp" or (
            self.pose == "auto"
            and registration.is_identity(prev.pose) and registration.is_identity(cur.pose)
        )
        if not use_icp:
            return relative_pose(prev, cur)
        T = registration.estimate_relative_pose(prev.xyz, cur.xyz, init=self._velocity)
        self._velocity = T
        return T

    def step(self, scan: Scan) -> np.ndarray:
        prev, self._prev = self._prev, scan
        if prev is None:
            self.last_T, self.last_objects = None, None
            return np.full(len(scan), -1, np.int64)
        T = self.relative_pose(prev, scan)
        self.last_T = T
        px, py, pz = transform(prev.points, T)
        if self.motion == "object":
            from dtsbench.fusers.objects import compensate_objects

            moved, self.last_objects = compensate_objects(np.stack([px, py, pz], 1), scan.xyz)
            px, py, pz = (np.ascontiguousarray(moved[:, k], dtype=np.float32) for k in range(3))
        match, _ = _match(px, py, pz, scan.points, self.gate, self.method, self.window,
                          self.layers, False)
        return match
