"""Relative pose between two scans by registration, for data without poses: open3d point-to-plane
ICP between voxel-downsampled scans, coarse to fine, in the convention of ``inv(cur.pose) @
prev.pose``, started from ``init`` (the ``Associator`` passes its last estimate: constant velocity).
"""
from __future__ import annotations

import numpy as np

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
