"""KITTI oxts (GPS/IMU) files and the devkit's conversion to poses (``convertOxtsToPose``).

A line per frame: lat, lon (degrees), alt (m), roll, pitch, yaw (rad), then 24 numbers not used.
The devkit's Mercator projection takes its scale from the first frame's latitude; the rotation is
Rz(yaw) @ Ry(pitch) @ Rx(roll); T_world_velo = T_world_imu @ inv(Tr_imu_velo), relative to the first scan.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from dtsbench.datasets.io import read_matrix_lines
from dtsbench.errors import DataError

EARTH_RADIUS = 6378137.0


def read_oxts(path: "str | Path") -> np.ndarray:
    """(F, K>=6) float64 rows of an oxts file (K = 30 for KITTI's own files)."""
    path = Path(path)
    rows = read_matrix_lines(path, what="oxts file", min_fields=6)
    if not len(rows):
        raise DataError(path, "oxts file is empty")
    return rows


def _rotation(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(F, 3, 3) Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    R = np.empty(roll.shape + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def imu_poses(oxts: np.ndarray) -> np.ndarray:
    """(F, 4, 4) IMU-to-world poses of oxts rows (Mercator, scale of the first latitude)."""
    oxts = np.asarray(oxts, dtype=np.float64)
    lat, lon, alt = oxts[:, 0], oxts[:, 1], oxts[:, 2]
    scale = np.cos(np.radians(lat[0]))
    T = np.tile(np.eye(4), (oxts.shape[0], 1, 1))
    T[:, 0, 3] = scale * EARTH_RADIUS * np.radians(lon)
    T[:, 1, 3] = scale * EARTH_RADIUS * np.log(np.tan(np.radians(90.0 + lat) / 2.0))
    T[:, 2, 3] = alt
    T[:, :3, :3] = _rotation(oxts[:, 3], oxts[:, 4], oxts[:, 5])
    return T


def relative_to_first(poses: np.ndarray) -> np.ndarray:
    """Poses expressed in the first pose's frame: inv(P_0) @ P_i."""
    return np.linalg.inv(poses[0]) @ poses


def velodyne_poses(oxts: np.ndarray, Tr_imu_velo: np.ndarray) -> np.ndarray:
    """(F, 4, 4) velodyne-to-world poses, world = the first frame's velodyne frame."""
    return relative_to_first(imu_poses(oxts) @ np.linalg.inv(Tr_imu_velo))
