"""The Scan record: one LiDAR sweep, the one type every stage of the pipeline shares."""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class Scan:
    """One sweep in the sensor frame.

    points    (N, 4) float32: x, y, z (metres, sensor frame: x forward, y left, z up), intensity
    pose      (4, 4) float64: sensor-to-world transform (world = the first scan's sensor frame for KITTI)
    timestamp seconds since the start of the sequence; sequence: its id ("0004"); frame: its index
    source    the file the points came from (for error messages), or None

    ``points`` and ``pose`` are read-only views: a plugin that edits them in place fails in one line
    instead of changing what the others score.
    """

    points: np.ndarray
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    timestamp: float = 0.0
    sequence: str = ""
    frame: int = 0
    source: str | None = None

    def __post_init__(self) -> None:
        pts = np.asarray(self.points)
        if pts.ndim != 2 or pts.shape[1] != 4:
            raise ValueError(f"Scan.points must be (N, 4), got {pts.shape}")
        pose = np.asarray(self.pose, dtype=np.float64)
        if pose.shape != (4, 4):
            raise ValueError(f"Scan.pose must be 4x4, got {pose.shape}")
        object.__setattr__(self, "points", read_only(pts.astype(np.float32, copy=False)))
        object.__setattr__(self, "pose", read_only(pose))

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def xyz(self) -> np.ndarray:
        """(N, 3) float32 view of the coordinates."""
        return self.points[:, :3]

    @property
    def intensity(self) -> np.ndarray:
        return self.points[:, 3]

    @property
    def stem(self) -> str:
        """The name of this scan's per-scan output files: its source file's name when that is a
        number (``000042`` of ``000042.bin``), else its frame number in six digits."""
        name = os.path.splitext(os.path.basename(self.source))[0] if self.source else ""
        return name if name.isdigit() else f"{int(self.frame):06d}"


def read_only(a: np.ndarray) -> np.ndarray:
    v = a.view()  # the caller's own array stays writable
    v.flags.writeable = False
    return v
