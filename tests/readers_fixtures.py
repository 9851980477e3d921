"""Builders of tiny on-disk data sets for the reader tests (real calib and label_02 text, made scans)."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from dtsbench.datasets.calib import read_tracking_calib
from dtsbench.datasets.io import write_bin
from dtsbench.datasets.kitti_tracking import read_label_02
from dtsbench.datasets.oxts import format_oxts, oxts_from_poses

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
TRACKING = DATA / "kitti-tracking-labels"
SEMKITTI = DATA / "semantickitti"
RAW = DATA / "kitti-raw-2011_09_26-unlabelled" / "velodyne_points" / "data"
REAL_LABELS = TRACKING / "training" / "label_02" / "0000.txt"
REAL_CALIB = TRACKING / "training" / "calib" / "0000.txt"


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
