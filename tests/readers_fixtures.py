"""Builders of tiny on-disk data sets for the reader tests (real calib and label_02 text, made scans),
and the writers of the formats the readers read (scans, labels, calib, oxts, SqueezeSeg images)."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from dtsbench.datasets.calib import TrackingCalib, read_tracking_calib
from dtsbench.datasets.kitti_tracking import read_label_02
from dtsbench.datasets.oxts import EARTH_RADIUS
from dtsbench.runtime.atomic import atomic_write_bytes, atomic_write_with
from dtsbench.sim.kitti_format import imu_to_velo
from dtsbench.sim.mesh import rot_x, rot_z

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
TRACKING = DATA / "kitti-tracking-labels"
SEMKITTI = DATA / "semantickitti"
RAW = DATA / "kitti-raw-2011_09_26-unlabelled" / "velodyne_points" / "data"
REAL_LABELS = TRACKING / "training" / "label_02" / "0000.txt"
REAL_CALIB = TRACKING / "training" / "calib" / "0000.txt"


def write_bin(path, points: np.ndarray) -> None:
    """(N, 4) points as a KITTI ``.bin`` (atomic)."""
    pts = np.ascontiguousarray(points, dtype="<f4")
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise ValueError(f"write_bin: points must be (N, 4), got {pts.shape}")
    atomic_write_bytes(path, pts.tobytes())


def write_label(path, classes: np.ndarray, instances: np.ndarray | None = None) -> None:
    """A ``.label`` file: class ids (0..65535; negative -> 0xFFFF ignore) | instances << 16 (atomic)."""
    cls = np.asarray(classes, dtype=np.int64)
    cls = np.where(cls < 0, 0xFFFF, cls)
    if (cls > 0xFFFF).any():
        raise ValueError("write_label: class ids must fit in 16 bits")
    raw = cls.astype(np.uint32)
    if instances is not None:
        inst = np.asarray(instances, dtype=np.int64)
        if inst.shape != cls.shape or (inst < 0).any() or (inst > 0xFFFF).any():
            raise ValueError("write_label: instances must be (N,) ids in 0..65535")
        raw |= inst.astype(np.uint32) << np.uint32(16)
    atomic_write_bytes(path, raw.astype("<u4").tobytes())


def split_label(raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(class ids, instance ids) of raw uint32 labels: lower and upper 16 bits."""
    raw = np.asarray(raw, dtype=np.uint32)
    return raw & np.uint32(0xFFFF), raw >> np.uint32(16)


def write_points(path, points: np.ndarray) -> None:
    """A scan in the format its suffix names: .bin, or .pcd / .ply (binary, with intensity) through open3d."""
    path = Path(path)
    if path.suffix.lower() == ".bin":
        return write_bin(path, points)
    import open3d as o3d

    pts = np.ascontiguousarray(points, dtype=np.float32)
    pcd = o3d.t.geometry.PointCloud()
    pcd.point.positions = o3d.core.Tensor(np.ascontiguousarray(pts[:, :3]))
    pcd.point.intensity = o3d.core.Tensor(np.ascontiguousarray(pts[:, 3:4]))

    def write(tmp: Path) -> None:
        if not o3d.t.io.write_point_cloud(str(tmp), pcd, write_ascii=False):
            raise OSError(f"{path}: open3d failed to write the point cloud")

    atomic_write_with(path, write)


def write_npy_scan(path, image: np.ndarray) -> None:
    """A (H, W, 6) float32 range image as a SqueezeSeg ``.npy`` (atomic)."""
    arr = np.ascontiguousarray(image, dtype=np.float32)
    if arr.ndim != 3 or arr.shape[2] != 6:
        raise ValueError(f"write_npy_scan: expected (H, W, 6), got {arr.shape}")

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            np.save(fh, arr)

    atomic_write_with(path, write)


def format_tracking_calib(calib: TrackingCalib, P: "list[np.ndarray] | None" = None) -> str:
    """Calibration text in the KITTI tracking spelling (P0..P3, R_rect, Tr_velo_cam, Tr_imu_velo)."""
    mats = list(P) if P is not None else [calib.P2] * 4
    mats[2] = calib.P2

    def row(key: str, m: np.ndarray) -> str:
        return key + " " + " ".join(f"{x:.12e}" for x in np.asarray(m).reshape(-1))

    lines = [row(f"P{i}", m) for i, m in enumerate(mats)]
    lines.append(row("R_rect", calib.R_rect[:3, :3]))
    lines.append(row("Tr_velo_cam", calib.Tr_velo_cam[:3, :4]))
    lines.append(row("Tr_imu_velo", calib.Tr_imu_velo[:3, :4]))
    return "\n".join(lines) + "\n"


def oxts_from_poses(T_world_imu: np.ndarray, lat0_deg: float = 49.0, lon0_deg: float = 8.4,
                    alt0: float = 110.0) -> np.ndarray:
    """The inverse of ``dtsbench.datasets.oxts.imu_poses``: (F, 30) oxts rows whose devkit poses are
    ``T_world_imu`` (x east, y north, z up) up to a constant shift (the first pose at lat0, lon0), so
    that ``relative_to_first`` of both agree; status flags set, the other extra columns 0."""
    T = np.asarray(T_world_imu, dtype=np.float64)
    scale = np.cos(np.radians(lat0_deg))
    x0 = scale * EARTH_RADIUS * np.radians(lon0_deg)
    y0 = scale * EARTH_RADIUS * np.log(np.tan(np.radians(90.0 + lat0_deg) / 2.0))
    x = T[:, 0, 3] - T[0, 0, 3] + x0
    y = T[:, 1, 3] - T[0, 1, 3] + y0
    lon = np.degrees(x / (scale * EARTH_RADIUS))
    lat = 2.0 * np.degrees(np.arctan(np.exp(y / (scale * EARTH_RADIUS)))) - 90.0
    R = T[:, :3, :3]
    pitch = -np.arcsin(np.clip(R[:, 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    out = np.zeros((T.shape[0], 30))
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


def rot_y(pitch: float) -> np.ndarray:
    c, s = np.cos(pitch), np.sin(pitch)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def poses_from_oxts(records: np.ndarray) -> np.ndarray:
    """The KITTI devkit's conversion (a reference): (F, 30) oxts -> (F, 4, 4) Velodyne poses relative
    to the first scan, with the simulator's calibration."""
    rec = np.asarray(records, float)
    scale = np.cos(np.deg2rad(rec[0, 0]))
    out = []
    for lat, lon, alt, roll, pitch, yaw in rec[:, :6]:
        T = np.eye(4)
        T[:3, 3] = (scale * np.deg2rad(lon) * EARTH_RADIUS,
                    scale * EARTH_RADIUS * np.log(np.tan(np.deg2rad(90.0 + lat) / 2)), alt)
        T[:3, :3] = rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)
        out.append(T @ np.linalg.inv(imu_to_velo()))
    out = np.asarray(out)
    return np.linalg.inv(out[0]) @ out


def have(path: Path) -> bool:
    return path.exists()


def sample_in_box(rng: np.random.Generator, box_loc, box_dims, ry, n: int) -> np.ndarray:
    """n points (rectified camera frame) well inside a KITTI box (upper part, away from the faces)."""
    h, w, l = box_dims
    local = np.column_stack([
        rng.uniform(-0.4 * l, 0.4 * l, n),
        rng.uniform(-0.85 * h, -0.4 * h, n),
        rng.uniform(-0.4 * w, 0.4 * w, n),
    ])
    c, s = np.cos(ry), np.sin(ry)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return local @ R.T + np.asarray(box_loc)


def rect_to_velo(rect: np.ndarray, calib) -> np.ndarray:
    Vinv = np.linalg.inv(calib.velo_to_rect)
    return rect @ Vinv[:3, :3].T + Vinv[:3, 3]


def imu_motion(frames: int, step: float = 1.0) -> np.ndarray:
    """IMU poses driving ``step`` metres a frame along a gentle curve."""
    T = np.tile(np.eye(4), (frames, 1, 1))
    for i in range(frames):
        yaw = 0.02 * i
        T[i, :2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        T[i, 0, 3] = step * i
        T[i, 1, 3] = 0.01 * i * i
    return T


def build_tracking(root: Path, frames: int = 2, seed: int = 0, seq: str = "0000") -> dict:
    """A KITTI tracking training folder with one sequence made from real labels and calib.

    Each frame's scan holds points inside every labelled 3D box of the real label_02 frame, points
    on the ground in front (in the camera's view, in no box, clear of DontCare regions) and points
    behind the sensor. Returns what was written: per frame the points and their expected classes.
    """
    rng = np.random.default_rng(seed)
    split = root / "training"
    (split / "calib").mkdir(parents=True, exist_ok=True)
    (split / "label_02").mkdir(parents=True, exist_ok=True)
    (split / "oxts").mkdir(parents=True, exist_ok=True)
    shutil.copy(REAL_CALIB, split / "calib" / f"{seq}.txt")
    lines = [ln for ln in REAL_LABELS.read_text().splitlines() if int(ln.split()[0]) < frames]
    (split / "label_02" / f"{seq}.txt").write_text("\n".join(lines) + "\n")
    calib = read_tracking_calib(REAL_CALIB)
    boxes = read_label_02(split / "label_02" / f"{seq}.txt")
    T_imu = imu_motion(frames)
    (split / "oxts" / f"{seq}.txt").write_text(format_oxts(oxts_from_poses(T_imu)))
    written = []
    for f in range(frames):
        b = boxes[f]
        parts, expect = [], []
        for k in range(len(b)):
            if b.dontcare[k]:
                continue
            rect = sample_in_box(rng, b.loc[k], b.dims[k], b.ry[k], 40)
            parts.append(rect_to_velo(rect, calib))
            expect.append(np.full(40, b.cls[k]))
        # ground in front of the car, right of the DontCare regions (which sit far left in the image)
        ground = np.column_stack([rng.uniform(7.5, 12, 60), rng.uniform(-3, -1.0, 60), np.full(60, -1.7)])
        parts.append(ground)
        expect.append(np.zeros(60, dtype=np.int64))
        behind = np.column_stack([rng.uniform(-20, -5, 30), rng.uniform(-5, 5, 30), rng.uniform(-1.5, 1, 30)])
        parts.append(behind)
        expect.append(np.full(30, -1))
        xyz = np.concatenate(parts)
        expected = np.concatenate(expect).astype(np.int64)
        # KITTI labels nothing outside the left colour image (1242 x 375): expect IGNORE there.
        rect_h = np.column_stack([xyz, np.ones(len(xyz))]) @ calib.velo_to_rect.T
        uvw = rect_h @ calib.P2.T
        u, v = uvw[:, 0] / uvw[:, 2], uvw[:, 1] / uvw[:, 2]
        seen = (uvw[:, 2] > 0) & (u >= 0) & (u < 1242) & (v >= 0) & (v < 375)
        expected[~seen] = -1
        pts = np.column_stack([xyz, rng.uniform(0, 1, len(xyz))]).astype(np.float32)
        write_bin(split / "velodyne" / seq / f"{f:06d}.bin", pts)
        written.append({"points": pts, "expected": expected, "in_fov": seen})
    return {"split": split, "calib": calib, "frames": written, "T_imu": T_imu, "boxes": boxes}
