"""KITTI oxts (GPS/IMU) files and the devkit's conversion to poses.

An oxts file has one line per frame of 30 numbers: lat, lon (degrees), alt (m), roll, pitch, yaw
(rad), then velocities, accelerations, angular rates, accuracies and status flags. Only the first
six are used; a line with fewer than six numbers is refused (naming file and line).

Poses follow the KITTI devkit (``convertOxtsToPose``): a Mercator projection with the scale taken
from the *first* frame's latitude,

    s  = cos(lat_0)
    tx = s * R_earth * lon * pi / 180
    ty = s * R_earth * ln(tan((90 + lat) * pi / 360))
    tz = alt

with R_earth = 6378137 m, and the rotation Rz(yaw) @ Ry(pitch) @ Rx(roll). That gives the IMU-to-world
pose of each frame; ``velodyne_poses`` turns it into the velodyne's (T_world_velo =
T_world_imu @ inv(Tr_imu_velo)) relative to the first scan (pose_0 = identity).
``oxts_from_poses`` is the inverse, for writers of synthetic sequences.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from dtsbench.datasets.io import read_matrix_lines
from dtsbench.errors import DataError

EARTH_RADIUS = 6378137.0
OXTS_FIELDS = 30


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
    T_world_velo = imu_poses(oxts) @ np.linalg.inv(Tr_imu_velo)
    return relative_to_first(T_world_velo)


def oxts_from_poses(
    T_world_imu: np.ndarray, lat0_deg: float = 49.0, lon0_deg: float = 8.4, alt0: float = 110.0
) -> np.ndarray:
    """Inverse of ``imu_poses``: (F, 30) oxts rows whose devkit poses are ``T_world_imu``.

    ``T_world_imu`` is (F, 4, 4) in a local metric frame (x east, y north, z up); the first pose's
    position is placed at (lat0, lon0), so ``imu_poses`` of the result equals ``T_world_imu`` up to
    a constant horizontal shift (and ``relative_to_first`` of both agree exactly); rotations must be free of gimbal lock (|pitch| < 90 deg). Columns 6..29
    (velocities, accelerations, ...) are written as 0 except the status flags.
    """
    T = np.asarray(T_world_imu, dtype=np.float64)
    scale = np.cos(np.radians(lat0_deg))
    x0 = scale * EARTH_RADIUS * np.radians(lon0_deg)
    y0 = scale * EARTH_RADIUS * np.log(np.tan(np.radians(90.0 + lat0_deg) / 2.0))
    # The first pose sits at (lat0, lon0) so that the devkit's scale (from the first latitude) is
    # the one used here; the devkit poses then equal T_world_imu up to T_world_imu[0]'s translation.
    x = T[:, 0, 3] - T[0, 0, 3] + x0
    y = T[:, 1, 3] - T[0, 1, 3] + y0
    lon = np.degrees(x / (scale * EARTH_RADIUS))
    lat = 2.0 * np.degrees(np.arctan(np.exp(y / (scale * EARTH_RADIUS)))) - 90.0
    R = T[:, :3, :3]
    pitch = -np.arcsin(np.clip(R[:, 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    out = np.zeros((T.shape[0], OXTS_FIELDS))
    out[:, 0], out[:, 1], out[:, 2] = lat, lon, T[:, 2, 3] - T[0, 2, 3] + alt0
    out[:, 3], out[:, 4], out[:, 5] = roll, pitch, yaw
    out[:, 25:30] = (4, 10, 4, 4, 4)  # navstat, numsats, posmode, velmode, orimode
    return out


def format_oxts(rows: np.ndarray) -> str:
    """oxts rows as file text (full precision for the pose fields)."""
    lines = []
    for r in np.asarray(rows, dtype=np.float64):
        head = " ".join(repr(float(v)) for v in r[:6])
        tail = " ".join(f"{v:.6g}" for v in r[6:])
        lines.append(f"{head} {tail}".rstrip())
    return "\n".join(lines) + "\n"
