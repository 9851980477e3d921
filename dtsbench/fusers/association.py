"""Data association between consecutive scans: each current point's nearest previous point.

``associate`` matches by ``method`` (docs/fusers.md): ``"projection"`` (default, exact,
``dtsbench.fusers.nn_search``), ``"fast"`` (without its proofs) or ``"kdtree"`` (scipy).
``Associator`` adds state, per-object motion compensation and, where the data has no poses, the
relative pose by open3d point-to-plane ICP (``estimate_relative_pose``, from the last estimate).
"""
from __future__ import annotations

import numpy as np

from dtsbench.scan import Scan

DEFAULT_GATE = 0.5
"""Metres: above a static point's distance to its match in the previous KITTI scan, below the ~1 m
a car at 10 m/s moves between 10 Hz scans (docs/fusers.md, "Defaults")."""

METHODS = ("projection", "fast", "kdtree")

DEFAULT_VOXELS = (1.0, 0.5)
"""Voxel sizes (m) of the coarse-to-fine ICP passes; each searches correspondences within two
voxels (enough for the ~1 m a car moves between 10 Hz scans from an identity start)."""


def _cloud(xyz: np.ndarray, voxel: float):
    import open3d as o3d
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, dtype=np.float64)))
    pc = pc.voxel_down_sample(voxel)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=20))
    return pc


def estimate_relative_pose(prev_xyz: np.ndarray, cur_xyz: np.ndarray, *, init: np.ndarray | None = None,
                           voxels: tuple[float, ...] = DEFAULT_VOXELS, max_iterations: int = 30) -> np.ndarray:
    """4x4 float64 transform of ``prev_xyz``'s frame into ``cur_xyz``'s frame, by ICP; ``init``
    (identity by default) unchanged where either scan has under 20 points after downsampling."""
    import open3d as o3d
    reg = o3d.pipelines.registration
    T = np.eye(4) if init is None else np.asarray(init, dtype=np.float64).copy()
    prev_xyz, cur_xyz = np.asarray(prev_xyz)[:, :3], np.asarray(cur_xyz)[:, :3]
    if len(prev_xyz) < 20 or len(cur_xyz) < 20:   # fewer still after downsampling
        return T
    for voxel in voxels:
        src, tgt = _cloud(prev_xyz, voxel), _cloud(cur_xyz, voxel)
        if len(src.points) < 20 or len(tgt.points) < 20:
            return T
        result = reg.registration_icp(src, tgt, 2.0 * voxel, T, reg.TransformationEstimationPointToPlane(),
                                      reg.ICPConvergenceCriteria(max_iteration=max_iterations))
        T = np.asarray(result.transformation, dtype=np.float64)
    return T


def is_identity(pose: np.ndarray, tol: float = 1e-9) -> bool:
    """Whether a 4x4 pose is (numerically) the identity: the mark of data without poses."""
    return bool(np.allclose(np.asarray(pose), np.eye(4), atol=tol, rtol=0.0))


def relative_pose(prev: Scan, cur: Scan) -> np.ndarray:
    """4x4 transform taking points of ``prev``'s sensor frame into ``cur``'s sensor frame."""
    return np.linalg.inv(cur.pose) @ prev.pose


def _match(prev_cols, cur_points, gate, method):
    """(match, squared distance) of the current points against the previous points' x, y, z
    float32 columns ``prev_cols`` (``nn_search.transform_points``' rows)."""
    from dtsbench.fusers.nn_search import kdtree_within, nearest_within
    if method == "kdtree":
        return kdtree_within(np.stack(prev_cols, 1), np.asarray(cur_points)[:, :3], gate)
    return nearest_within(tuple(prev_cols), cur_points, gate, exact=method == "projection")


def _check(gate: float, method: str) -> None:
    if method not in METHODS:
        raise ValueError(f"unknown association method {method!r}; choose from {', '.join(METHODS)}")
    if not gate > 0:
        raise ValueError(f"gate must be a positive distance in metres, got {gate!r}")


def associate(prev: Scan, cur: Scan, *, gate: float = DEFAULT_GATE, method: str = "projection",
              T: np.ndarray | None = None, return_distance: bool = False):
    """(N_cur,) int64 index into ``prev``'s points of each current point's nearest previous point
    within ``gate`` metres (-1 where none), after moving ``prev`` into ``cur``'s frame with
    ``T`` (default: the relative pose ``inv(cur.pose) @ prev.pose``); with ``return_distance``
    also the squared distances (inf where unmatched)."""
    from dtsbench.fusers.nn_search import transform_points
    _check(gate, method)
    T = relative_pose(prev, cur) if T is None else np.asarray(T, np.float64)
    match, d2 = _match(transform_points(prev.points, T), cur.points, gate, method)
    return (match, d2) if return_distance else match


POSE_MODES = ("auto", "data", "icp")
MOTION_MODES = ("ego", "object")


class Associator:
    """Stateful association along a sequence: ``step(scan)`` matches ``scan`` to the scan given
    to the previous ``step`` and returns (N,) int64 indices into that scan's points (-1: no match;
    all -1 for the first scan after ``reset``).

    pose    "data": the scans' poses; "icp": registration (``estimate_relative_pose``);
            "auto" (default): the data's poses unless both are the identity (no poses), then ICP
    motion  "ego" (default): the relative pose only; "object": also move each moving object by
            its own rigid motion (``dtsbench.fusers.objects``; what ``like_bayes`` sets)
    gate, method: as for ``associate``.
    After each step, ``last_T`` is the relative pose used and ``last_objects`` what was moved.
    """

    def __init__(self, *, gate: float = DEFAULT_GATE, method: str = "projection",
                 pose: str = "auto", motion: str = "ego"):
        gate = float(gate)
        _check(gate, method)
        for what, value, modes in (("pose", pose, POSE_MODES), ("motion", motion, MOTION_MODES)):
            if value not in modes:
                raise ValueError(f"{what} must be one of {', '.join(modes)}, got {value!r}")
        self.gate, self.method, self.pose, self.motion = gate, method, pose, motion
        self.reset()

    @classmethod
    def like_bayes(cls, **overrides) -> "Associator":
        """The association the built-in fusers (bayes, vote, ema) use by default: ``motion="object"``,
        this class's other defaults; ``overrides`` (gate, method, pose, motion) change any of them."""
        return cls(**{"motion": "object", **overrides})

    def reset(self) -> None:
        self._prev: Scan | None = None
        self._velocity = np.eye(4)
        self.last_T: np.ndarray | None = None
        self.last_objects = None

    def relative_pose(self, prev: Scan, cur: Scan) -> np.ndarray:
        if self.pose == "data" or (self.pose == "auto" and not (is_identity(prev.pose) and is_identity(cur.pose))):
            return relative_pose(prev, cur)
        self._velocity = estimate_relative_pose(prev.xyz, cur.xyz, init=self._velocity)
        return self._velocity

    def step(self, scan: Scan) -> np.ndarray:
        prev, self._prev = self._prev, scan
        if prev is None or not len(prev) or not len(scan):   # nothing to match: every point starts afresh
            self.last_T, self.last_objects = None, None
            return np.full(len(scan), -1, np.int64)
        from dtsbench.fusers.nn_search import transform_points
        self.last_T = T = self.relative_pose(prev, scan)
        cols = transform_points(prev.points, T)
        if self.motion == "object":
            from dtsbench.fusers.objects import compensate_objects
            self.last_objects = objects = compensate_objects(cols.T, scan.points)
            cols[:, objects.points] = objects.xyz.T
        return _match(cols, scan.points, self.gate, self.method)[0]
