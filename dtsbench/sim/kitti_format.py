"""KITTI tracking text formats as the simulator writes them: calib, oxts and label_02 lines.

The calibration is KITTI's own (tracking training sequence 0000), in the tracking spelling; poses go
out as oxts records whose devkit conversion (``dtsbench.datasets.oxts``) gives back the Velodyne poses.
"""
from __future__ import annotations

import numpy as np

from dtsbench.datasets.calib import homogeneous
from dtsbench.datasets.oxts import EARTH_RADIUS
from dtsbench.sim.mesh import apply, rot_z

IMAGE_WIDTH, IMAGE_HEIGHT = 1242, 375

# KITTI tracking calibration of training sequence 0000 (row-major).
P_MATRICES = {
    "P0": [7.215377e02, 0.0, 6.095593e02, 0.0, 0.0, 7.215377e02, 1.728540e02, 0.0, 0.0, 0.0, 1.0, 0.0],
    "P1": [7.215377e02, 0.0, 6.095593e02, -3.875744e02, 0.0, 7.215377e02, 1.728540e02, 0.0, 0.0, 0.0, 1.0, 0.0],
    "P2": [7.215377e02, 0.0, 6.095593e02, 4.485728e01, 0.0, 7.215377e02, 1.728540e02, 2.163791e-01, 0.0, 0.0, 1.0, 2.745884e-03],
    "P3": [7.215377e02, 0.0, 6.095593e02, -3.395242e02, 0.0, 7.215377e02, 1.728540e02, 2.199936e00, 0.0, 0.0, 1.0, 2.729905e-03],
}
R_RECT = [9.999239e-01, 9.837760e-03, -7.445048e-03, -9.869795e-03, 9.999421e-01, -4.278459e-03,
          7.402527e-03, 4.351614e-03, 9.999631e-01]
TR_VELO_CAM = [7.533745e-03, -9.999714e-01, -6.166020e-04, -4.069766e-03, 1.480249e-02, 7.280733e-04,
               -9.998902e-01, -7.631618e-02, 9.998621e-01, 7.523790e-03, 1.480755e-02, -2.717806e-01]
TR_IMU_VELO = [9.999976e-01, 7.553071e-04, -2.035826e-03, -8.086759e-01, -7.854027e-04, 9.998898e-01,
               -1.482298e-02, 3.195559e-01, 2.024406e-03, 1.482454e-02, 9.998881e-01, -7.997231e-01]

# Where the simulated drives are: Karlsruhe, like KITTI's.
ORIGIN_LAT, ORIGIN_LON, ORIGIN_ALT = 49.0110000000, 8.4220000000, 114.0


def p2() -> np.ndarray:
    return np.asarray(P_MATRICES["P2"], float).reshape(3, 4)


def velo_to_cam_rect() -> np.ndarray:
    """4x4 map from Velodyne coordinates to rectified camera coordinates (R_rect @ Tr_velo_cam)."""
    return homogeneous(np.reshape(R_RECT, (3, 3))) @ homogeneous(np.reshape(TR_VELO_CAM, (3, 4)))


def imu_to_velo() -> np.ndarray:
    return homogeneous(np.reshape(TR_IMU_VELO, (3, 4)))


def calib_text() -> str:
    """A calib/SSSS.txt in KITTI's tracking spelling."""
    fmt = lambda vals: " ".join(f"{v:.12e}" for v in vals)  # noqa: E731
    rigid = (("R_rect", R_RECT), ("Tr_velo_cam", TR_VELO_CAM), ("Tr_imu_velo", TR_IMU_VELO))
    lines = [f"{k}: {fmt(v)}" for k, v in P_MATRICES.items()] + [f"{k} {fmt(v)}" for k, v in rigid]
    return "\n".join(lines) + "\n"


def camera_fov(points_velo: np.ndarray) -> np.ndarray:
    """(N,) bool: which Velodyne-frame points fall inside the left colour camera's image (P2)."""
    cam = apply(velo_to_cam_rect(), points_velo[:, :3])
    uvw = apply(p2(), cam)
    z = uvw[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = uvw[:, 0] / z
        v = uvw[:, 1] / z
    return (cam[:, 2] > 0) & (z > 0) & (u >= 0) & (u < IMAGE_WIDTH) & (v >= 0) & (v < IMAGE_HEIGHT)


def _euler_zyx(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) with R = Rz(yaw) Ry(pitch) Rx(roll)."""
    pitch = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
    roll = float(np.arctan2(R[2, 1], R[2, 2]))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return roll, pitch, yaw


def oxts_records(velo_poses: np.ndarray, heading: float = 0.0) -> np.ndarray:
    """(F, 30) oxts values whose devkit poses are ``velo_poses`` (F, 4, 4), relative to frame 0: the
    world frame placed at ORIGIN_LAT/LON/ALT, its x axis ``heading`` radians from east; velocities,
    accelerations and angular rates are finite differences of the same poses."""
    poses = np.asarray(velo_poses, float)
    F = len(poses)
    imu = poses @ imu_to_velo()                      # T_world_imu = T_world_velo @ Tr_imu_velo
    lat0 = float(f"{ORIGIN_LAT:.14f}")   # as the file prints it
    scale = np.cos(np.deg2rad(lat0))
    mx0 = scale * np.deg2rad(ORIGIN_LON) * EARTH_RADIUS
    my0 = scale * EARTH_RADIUS * np.log(np.tan(np.deg2rad(90.0 + lat0) / 2))
    A = np.eye(4)
    A[:3, :3] = rot_z(heading)
    A[:3, 3] = np.array([mx0, my0, ORIGIN_ALT]) - A[:3, :3] @ imu[0, :3, 3]
    merc = A @ imu                                    # IMU poses in Mercator metres
    out = np.zeros((F, 30))
    for i in range(F):
        mx, my, mz = merc[i, :3, 3]
        lon = np.rad2deg(mx / (scale * EARTH_RADIUS))
        lat = np.rad2deg(2 * np.arctan(np.exp(my / (scale * EARTH_RADIUS)))) - 90.0
        # KITTI's Tr_imu_velo is orthonormal only to ~1e-7, so the IMU rotation is taken as the
        # nearest rotation (polar decomposition); poses come back within ~1e-7 rad and ~1e-5 m.
        U, _, Vt = np.linalg.svd(merc[i, :3, :3])
        out[i, :6] = (lat, lon, mz, *_euler_zyx(U @ Vt))   # then roll, pitch, yaw
    out[0, 0] = lat0
    # Motion in the IMU frame by central differences (10 Hz).
    dt = 0.1
    vel = np.gradient(merc[:, :3, 3], dt, axis=0) if F > 1 else np.zeros((F, 3))
    acc = np.gradient(vel, dt, axis=0) if F > 1 else np.zeros((F, 3))
    wz = np.gradient(np.unwrap(out[:, 5]), dt) if F > 1 else np.zeros(F)
    for i in range(F):
        Rt = merc[i, :3, :3].T
        v_body = Rt @ vel[i]
        a_body = Rt @ (acc[i] + np.array([0.0, 0.0, 9.81]))
        w_body = Rt @ np.array([0.0, 0.0, wz[i]])
        out[i, 6:8] = (vel[i, 1], vel[i, 0])          # vn, ve
        out[i, 8:11] = v_body                          # vf, vl, vu
        out[i, 11:14] = a_body                         # ax, ay, az
        out[i, 14:17] = a_body                         # af, al, au
        out[i, 17:20] = w_body                         # wx, wy, wz
        out[i, 20:23] = w_body                         # wf, wl, wu
    out[:, 23] = 0.05    # pos_accuracy (m)
    out[:, 24] = 0.02    # vel_accuracy (m/s)
    out[:, 25:30] = (4, 10, 4, 4, 6)  # navstat, numsats, posmode, velmode, orimode
    return out


def oxts_text(records: np.ndarray) -> str:
    lines = []
    for r in records:
        head = " ".join(f"{v:.14f}" for v in r[:6])
        mid = " ".join(f"{v:.10f}" for v in r[6:25])
        tail = " ".join(str(int(v)) for v in r[25:30])
        lines.append(f"{head} {mid} {tail}")
    return "\n".join(lines) + "\n"


def box_to_camera(bottom_world: np.ndarray, yaw_world: float, T_velo_world: np.ndarray):
    """Bottom centre (3,) and rotation_y of a box in rectified camera coordinates."""
    M = velo_to_cam_rect() @ T_velo_world
    loc = M[:3, :3] @ bottom_world + M[:3, 3]
    d = M[:3, :3] @ np.array([np.cos(yaw_world), np.sin(yaw_world), 0.0])
    return loc, float(np.arctan2(-d[2], d[0]))


def wrap_angle(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def box_corners_cam(loc: np.ndarray, ry: float, dims) -> np.ndarray:
    """(8, 3) corners of a KITTI box (h, w, l) at bottom centre ``loc`` with ``rotation_y``."""
    h, w, l = dims
    x = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * l / 2
    y = np.array([0, 0, 0, 0, -1, -1, -1, -1]) * h
    z = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * w / 2
    c, s = np.cos(ry), np.sin(ry)
    return (np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ np.stack([x, y, z])).T + loc   # R_y(ry) @ corners


def image_box(corners_cam: np.ndarray) -> tuple[np.ndarray, float]:
    """(x1, y1, x2, y2) clipped to the image, and the truncated fraction of the unclipped box."""
    hom = np.concatenate([corners_cam, np.ones((8, 1))], axis=1) @ p2().T
    z = np.maximum(hom[:, 2], 0.1)
    u, v = hom[:, 0] / z, hom[:, 1] / z
    raw = np.array([u.min(), v.min(), u.max(), v.max()])
    clipped = np.clip(raw, 0, (IMAGE_WIDTH - 1, IMAGE_HEIGHT - 1) * 2)
    area = max((raw[2] - raw[0]) * (raw[3] - raw[1]), 1e-9)
    carea = max((clipped[2] - clipped[0]) * (clipped[3] - clipped[1]), 0.0)
    truncated = float(np.clip(1.0 - carea / area, 0.0, 1.0))
    if np.any(hom[:, 2] <= 0.1):
        truncated = max(truncated, 0.5)
    return clipped, truncated


def label_line(frame: int, track_id: int, kitti_type: str, truncated: int, occluded: int,
               alpha: float, bbox, dims, loc, ry: float) -> str:
    vals = [alpha, *bbox, *dims, *loc, ry]   # dims: h, w, l
    return f"{frame} {track_id} {kitti_type} {truncated} {occluded} " + " ".join(f"{v:.6f}" for v in vals)
