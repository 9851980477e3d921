"""Data association between consecutive scans: each current point's nearest previous point.

``associate(prev, cur)`` brings the previous scan's points into the current sensor frame with
the relative pose ``inv(cur.pose) @ prev.pose`` and matches every current point to its nearest
previous point (Euclidean, 3D) within ``gate`` metres; -1 where none is that close.

Three methods:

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

METHODS = ("projection", "fast", "kdtree")

PARALLEL = True
"""Run the compiled grid search on all numba threads (``numba.set_num_threads`` or the
environment variable NUMBA_NUM_THREADS choose how many)."""


def relative_pose(prev: Scan, cur: Scan) -> np.ndarray:
    """4x4 transform taking points of ``prev``'s sensor frame into ``cur``'s sensor frame."""
    return np.linalg.inv(cur.pose) @ prev.pose


def transform(xyz: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x, y, z float32 columns of ``xyz`` (N, >=3) moved by the 4x4 ``T`` (one compiled pass;
    float32 arithmetic in the order of the numpy expression R @ p + t)."""
    from dtsbench.fusers.nn_search import transform_points

    out = transform_points(xyz, T)
    return out[0], out[1], out[2]


def _match(px, py, pz, cur_points, gate, method):
    """(match, squared distance) of the current points against the moved previous columns
    px, py, pz with ``method``."""
    if method == "kdtree":
        return _match_kdtree(np.stack([px, py, pz], 1), np.asarray(cur_points)[:, :3], gate)
    from dtsbench.fusers.nn_search import nearest_within

    cx, cy, cz = (np.ascontiguousarray(cur_points[:, k], dtype=np.float32) for k in range(3))
    return nearest_within((px, py, pz), (cx, cy, cz), gate, exact=method == "projection",
                          parallel=PARALLEL)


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


def _check(gate: float, method: str) -> None:
    if method not in METHODS:
        raise ValueError(f"unknown association method {method!r}; choose from {', '.join(METHODS)}")
    if not gate > 0:
        raise ValueError(f"gate must be a positive distance in metres, got {gate!r}")


def match_points(prev_xyz: np.ndarray, cur_xyz: np.ndarray, *, gate: float = DEFAULT_GATE,
                 method: str = "projection", return_distance: bool = False):
    """Nearest ``prev_xyz`` point (both (N, 3), already in one frame) of each ``cur_xyz`` point
    within ``gate``: (N_cur,) int64 indices, -1 where none; with ``return_distance`` also the
    squared distances (inf where unmatched)."""
    _check(gate, method)
    prev_xyz = np.asarray(prev_xyz, np.float32)
    cur_xyz = np.asarray(cur_xyz, np.float32)
    px, py, pz = (np.ascontiguousarray(prev_xyz[:, k]) for k in range(3))
    match, d2 = _match(px, py, pz, cur_xyz, gate, method)
    return (match, d2) if return_distance else match


def associate(prev: Scan, cur: Scan, *, gate: float = DEFAULT_GATE, method: str = "projection",
              T: np.ndarray | None = None, return_distance: bool = False):
    """(N_cur,) int64 index into ``prev``'s points of each current point's nearest previous point
    within ``gate`` metres (-1 where none), after moving ``prev`` into ``cur``'s frame with
    ``T`` (default: the relative pose ``inv(cur.pose) @ prev.pose``)."""
    _check(gate, method)
    T = relative_pose(prev, cur) if T is None else np.asarray(T, np.float64)
    px, py, pz = transform(prev.points, T)
    match, d2 = _match(px, py, pz, cur.points, gate, method)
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
    gate, method: as for ``associate``.
    After each step, ``last_T`` is the relative pose used and ``last_objects`` what was moved.
    """

    def __init__(self, *, gate: float = DEFAULT_GATE, method: str = "projection",
                 pose: str = "auto", motion: str = "ego"):
        gate = float(gate)
        _check(gate, method)
        if pose not in POSE_MODES:
            raise ValueError(f"pose must be one of {', '.join(POSE_MODES)}, got {pose!r}")
        if motion not in MOTION_MODES:
            raise ValueError(f"motion must be one of {', '.join(MOTION_MODES)}, got {motion!r}")
        self.gate, self.method, self.pose, self.motion = gate, method, pose, motion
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
        match, _ = _match(px, py, pz, scan.points, self.gate, self.method)
        return match
