"""SemanticKITTI reader: ``sequences/NN/{velodyne,labels}``, ``poses.txt``, ``calib.txt``, ``times.txt``.

The root is the folder holding ``sequences/``, that folder, or one sequence folder. Raw label ids go
through the official learning map (``dtsbench/data/semantic-kitti.yaml``) to ``classes="objects"``
(default; ``semantic-kitti-objects.yaml``) or ``"semantic-kitti-19"`` (learning id - 1); ids the map
does not know are IGNORE. A frame without a ``.label`` has labels None. Poses: inv(Tr) @ P_i @ Tr
relative to the first scan (identity, with a warning, without ``poses.txt``); timestamps from
``times.txt`` relative to the first scan, else frame * 0.1 s.
"""
from __future__ import annotations

import os
import warnings
from functools import lru_cache
from pathlib import Path

import numpy as np

from dtsbench.datasets.base import Dataset, Frame, Sequence
from dtsbench.datasets.calib import read_odometry_calib
from dtsbench.datasets.io import (cannot_read, check_rigid, finite_points, frame_number, list_frames, read_bin, read_label,
                                  read_matrix_lines, warn_ignored)
from dtsbench.datasets.oxts import relative_to_first
from dtsbench.errors import DataError
from dtsbench.labels import IGNORE, OBJECTS, SEMANTIC_KITTI_19, ClassSet, get_class_set, load_yaml
from dtsbench.scan import Scan

CLASS_SETS = ("objects", "semantic-kitti-19")


@lru_cache(maxsize=None)
def known_raw_ids() -> np.ndarray:
    """(65536,) bool: the raw ids the SemanticKITTI label map knows (unlabeled 0 included)."""
    known = np.zeros(1 << 16, dtype=bool)
    known[[int(k) for k in load_yaml("semantic-kitti")["learning_map"]]] = True
    known.setflags(write=False)
    return known


@lru_cache(maxsize=None)
def label_lut(classes: str) -> np.ndarray:
    """(65536,) int64 lookup table: raw SemanticKITTI id (lower 16 bits) -> class id or IGNORE."""
    cfg = load_yaml("semantic-kitti")
    lut = np.full(1 << 16, IGNORE, dtype=np.int64)
    learn = {int(k): int(v) for k, v in cfg["learning_map"].items()}
    ignored = {int(k) for k, v in cfg["learning_ignore"].items() if v}
    if classes == "semantic-kitti-19":
        for raw, lid in learn.items():
            lut[raw] = IGNORE if lid in ignored else lid - 1
    elif classes == "objects":
        red = load_yaml("semantic-kitti-objects")
        default = OBJECTS.index(red["default"])
        by_name = {SEMANTIC_KITTI_19.names[i]: i + 1 for i in range(len(SEMANTIC_KITTI_19))}
        to_obj = {by_name[k]: OBJECTS.index(v) for k, v in red["map"].items()}
        for raw, lid in learn.items():
            lut[raw] = IGNORE if lid in ignored else to_obj.get(lid, default)
    else:
        raise ValueError(classes)
    lut.setflags(write=False)
    return lut


def _has_scans(folder: Path) -> bool:
    """Whether a folder holds .bin files directly (SemanticKITTI's velodyne/, not KITTI tracking's);
    one that cannot be listed is refused naming it."""
    try:
        return folder.is_dir() and any(p.suffix == ".bin" for p in folder.iterdir())
    except PermissionError as exc:
        raise cannot_read(folder, exc, "folder") from None
    except OSError:
        return False


class SemanticKittiSequence(Sequence):
    """One ``sequences/NN`` folder, read scan by scan."""

    def __init__(self, folder: Path, classes: str):
        self.id = folder.name
        self.folder = folder
        self._lut8 = label_lut(classes).astype(np.int8)  # small enough to stay in cache
        self.scans = list_frames(folder / "velodyne", (".bin",))
        self.numbers = [frame_number(p) for p in self.scans]
        self.label_dir = folder / "labels"
        self.poses = self._read_poses()
        self.times = self._read_times()

    def _read_poses(self) -> np.ndarray | None:
        poses_path = self.folder / "poses.txt"
        if not self.scans:
            return None
        if not poses_path.is_file():
            warnings.warn(f"{poses_path}: not found; every pose of sequence {self.id} is the identity", stacklevel=3)
            return None
        calib_path = self.folder / "calib.txt"
        if not calib_path.is_file():
            raise DataError(calib_path, "calibration file not found (needed to read poses.txt in the velodyne frame)")
        Tr = read_odometry_calib(calib_path)
        rows = read_matrix_lines(poses_path)
        if rows.shape[1] != 12:
            raise DataError(poses_path, f"{rows.shape[1]} values a line, expected 12 (a row-major 3x4 pose)")
        need = max(self.numbers) + 1
        if rows.shape[0] < need:
            raise DataError(poses_path, f"has {rows.shape[0]} poses, the scans go up to frame {need - 1}")
        cam = np.tile(np.eye(4), (rows.shape[0], 1, 1))
        cam[:, :3, :4] = rows.reshape(-1, 3, 4)
        check_rigid(cam[self.numbers], poses_path, "pose of frame", ids=self.numbers)
        return relative_to_first((np.linalg.inv(Tr) @ cam @ Tr)[self.numbers])

    def _read_times(self) -> np.ndarray:
        times_path = self.folder / "times.txt"
        if not self.scans or not times_path.is_file():
            return np.asarray(self.numbers, dtype=np.float64) * 0.1
        t = read_matrix_lines(times_path)
        if t.shape[0] < max(self.numbers) + 1 or t.shape[1] != 1:
            raise DataError(times_path, f"expected one time a line for frames 0..{max(self.numbers)}")
        back = np.flatnonzero(np.diff(t[:, 0]) <= 0)
        if back.size:
            k = int(back[0]) + 1   # 0-based line of the first time that does not increase
            raise DataError(times_path, f"line {k + 1}: time {t[k, 0]:g} s is not after line {k}'s "
                                        f"{t[k - 1, 0]:g} s; the times of a sequence must increase")
        t = t[self.numbers, 0]
        return t - t[0]

    def __len__(self) -> int:
        return len(self.scans)

    @property
    def has_labels(self) -> bool:
        return self.label_dir.is_dir() and any(self.label_dir.glob("*.label"))

    def label_path(self, index: int) -> Path:
        return self.label_dir / (self.scans[index].stem + ".label")

    def frame(self, index: int) -> Frame:
        path = self.scans[index]
        raw_points = read_bin(path)
        points, keep = finite_points(raw_points, path)
        scan = Scan(points=points, pose=self.poses[index] if self.poses is not None else np.eye(4),
                    timestamp=float(self.times[index]), sequence=self.id, frame=self.numbers[index],
                    source=os.fspath(path))
        lpath = self.label_path(index)
        if not lpath.is_file():
            if lpath.exists() or lpath.is_symlink():
                warn_ignored(lpath, "not a regular file (a folder or a broken link): the scan is treated as "
                                    "unlabelled", files=1)
            return Frame(scan, None, None, kept=keep)
        raw = read_label(lpath, raw_points.shape[0], keep)
        halves = raw.view("<u2")  # little-endian uint32: lower 16 bits first, then upper 16
        sem = halves[0::2]
        labels = self._lut8.take(sem).astype(np.int64)
        unknown = ~known_raw_ids().take(sem)
        if unknown.any():
            ids = np.unique(sem[unknown])
            shown = ", ".join(str(int(i)) for i in ids[:5]) + (", ..." if len(ids) > 5 else "")
            warn_ignored(lpath, f"{int(unknown.sum())} points have raw label ids not in the label map ({shown}): "
                                "scored as ignored", points=int(unknown.sum()))
        return Frame(scan, labels, halves[1::2].astype(np.int64), kept=keep)


class SemanticKittiDataset(Dataset):
    """SemanticKITTI (and KITTI odometry) sequences."""

    format = "semantic_kitti"
    description = "sequences/NN/velodyne/*.bin with labels/*.label, poses.txt, calib.txt (SemanticKITTI)"

    def __init__(self, root: "str | os.PathLike[str]", classes: str | None = None):
        super().__init__(root, classes)
        self._class_name = classes or "objects"
        if self._class_name not in CLASS_SETS:
            raise DataError(self.root, f"SemanticKITTI offers the class sets {', '.join(CLASS_SETS)}, not {classes!r}")
        if (self.root / "velodyne").is_dir():   # one sequence folder
            folders = [self.root]
        else:
            base = self.root / "sequences" if (self.root / "sequences").is_dir() else self.root
            folders = sorted(p for p in base.iterdir() if p.is_dir() and _has_scans(p / "velodyne"))
        if not folders:
            raise DataError(self.root, "no SemanticKITTI sequence folders (sequences/NN/velodyne/)")
        self._folders = {p.name: p for p in folders}
        self._cache: dict[str, SemanticKittiSequence] = {}

    @classmethod
    def detect(cls, root: Path) -> bool:
        if (root / "velodyne").is_dir():
            return any((root / n).exists() for n in ("labels", "poses.txt", "calib.txt"))
        base = root / "sequences" if (root / "sequences").is_dir() else root
        try:
            return any(p.is_dir() and _has_scans(p / "velodyne") for p in base.iterdir())
        except OSError:
            return False

    @property
    def classes(self) -> ClassSet:
        return get_class_set(self._class_name)

    @property
    def sequences(self) -> list[str]:
        return list(self._folders)

    def sequence(self, seq_id: str) -> SemanticKittiSequence:
        if seq_id not in self._folders:
            raise DataError(self.root, f"no sequence {seq_id!r}; sequences: {', '.join(self._folders)}")
        if seq_id not in self._cache:
            self._cache[seq_id] = SemanticKittiSequence(self._folders[seq_id], self._class_name)
        return self._cache[seq_id]
