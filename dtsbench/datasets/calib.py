"""KITTI calibration files: the tracking ``calib/SSSS.txt`` and the odometry ``calib.txt``.

Lines of ``KEY VALUES...`` or ``KEY: VALUES...``; the object-detection spellings (R0_rect,
Tr_velo_to_cam, Tr_imu_to_velo) are accepted beside the tracking ones. Rigid matrices come back as
4x4 float64 transforms, P as 3x4.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dtsbench.datasets.io import check_rigid, read_text
from dtsbench.errors import DataError

# canonical name -> accepted spellings
_ALIASES = {**{k: (k,) for k in ("P0", "P1", "P2", "P3", "Tr")}, "R_rect": ("R_rect", "R0_rect", "R_rect_00", "R0"),
            "Tr_velo_cam": ("Tr_velo_cam", "Tr_velo_to_cam"), "Tr_imu_velo": ("Tr_imu_velo", "Tr_imu_to_velo")}
_SPELLING = {alias: canon for canon, aliases in _ALIASES.items() for alias in aliases}


def read_calib_file(path: "str | Path") -> dict[str, np.ndarray]:
    """Every ``KEY[:] numbers`` line of a calibration file, under its canonical name, as 1-D arrays."""
    path = Path(path)
    out: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(read_text(path, "calibration file").splitlines(), start=1):
        line = line.strip()
        if not line:
            continue
        key, sep, rest = line.partition(":")
        if not sep or " " in key.strip():
            key, _, rest = line.partition(" ")
        key = key.strip()
        try:
            values = np.array([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError:
            if key in _SPELLING:
                raise DataError(path, f"line {lineno}: {key!r} is not followed by numbers") from None
            continue  # a line we do not use (e.g. calib_time: 09-Jan-2012 13:57:47)
        out[_SPELLING.get(key, key)] = values
    return out


def _matrix(path: Path, values: dict[str, np.ndarray], name: str, shape: tuple[int, int]) -> np.ndarray:
    if name not in values:
        raise DataError(path, f"calibration has no {' / '.join(_ALIASES.get(name, (name,)))} line")
    v = values[name]
    if v.size != shape[0] * shape[1]:
        raise DataError(path, f"{name} has {v.size} values, expected {shape[0] * shape[1]}")
    return v.reshape(shape)


def homogeneous(m: np.ndarray) -> np.ndarray:
    """A 3x3 or 3x4 matrix as a 4x4 homogeneous transform."""
    out = np.eye(4)
    out[: m.shape[0], : m.shape[1]] = m
    return out


@dataclass(frozen=True)
class TrackingCalib:
    """A KITTI tracking sequence's calibration.

    P2           (3, 4) projection of the left colour camera (rectified frame -> pixels)
    R_rect       (4, 4) rectifying rotation of camera 0
    Tr_velo_cam  (4, 4) velodyne -> camera 0 (unrectified)
    Tr_imu_velo  (4, 4) IMU -> velodyne
    """

    P2: np.ndarray
    R_rect: np.ndarray
    Tr_velo_cam: np.ndarray
    Tr_imu_velo: np.ndarray

    @property
    def velo_to_rect(self) -> np.ndarray:
        """(4, 4) velodyne -> rectified camera frame: R_rect @ Tr_velo_cam."""
        return self.R_rect @ self.Tr_velo_cam


def read_tracking_calib(path: "str | Path") -> TrackingCalib:
    """A KITTI tracking ``calib/SSSS.txt`` (either key spelling)."""
    path = Path(path)
    v = read_calib_file(path)
    rigid = {name: check_rigid(homogeneous(_matrix(path, v, name, shape)), path, name)
             for name, shape in (("R_rect", (3, 3)), ("Tr_velo_cam", (3, 4)), ("Tr_imu_velo", (3, 4)))}
    return TrackingCalib(P2=_matrix(path, v, "P2", (3, 4)), **rigid)


def read_odometry_calib(path: "str | Path") -> np.ndarray:
    """The ``Tr`` (velodyne -> camera 0, 4x4) of a KITTI odometry / SemanticKITTI ``calib.txt``."""
    path = Path(path)
    v = read_calib_file(path)
    if "Tr" not in v and "Tr_velo_cam" in v:
        v["Tr"] = v["Tr_velo_cam"]
    return check_rigid(homogeneous(_matrix(path, v, "Tr", (3, 4))), path, "Tr")
