"""Plain folder of scans (predict-only): ``.bin`` / ``.pcd`` / ``.ply`` files, no labels, no poses.

The scan files lie in the root, ``velodyne/`` or ``velodyne_points/data/`` (KITTI raw) and form one
sequence named after the root, ordered by frame number where the names are numbers (else by name).
Every pose is the identity; timestamps are the position in the sequence * 0.1 s.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dtsbench.datasets.base import Dataset, Frame, Sequence
from dtsbench.datasets.io import SCAN_SUFFIXES, finite_points, frame_number, list_frames, read_points
from dtsbench.errors import DataError
from dtsbench.labels import OBJECTS, ClassSet, get_class_set
from dtsbench.scan import Scan

SUBFOLDERS = ("velodyne", "velodyne_points/data")


def scan_folder(root: Path) -> Path:
    """The folder that holds the scan files: the root, or a known subfolder of it."""
    return next((root / s for s in SUBFOLDERS if (root / s).is_dir() and list_frames(root / s, SCAN_SUFFIXES)), root)


class FolderSequence(Sequence):
    """The scan files of one folder."""

    has_labels = False

    def __init__(self, seq_id: str, files: list[Path]):
        self.id = seq_id
        self.files = files

    def __len__(self) -> int:
        return len(self.files)

    def frame(self, index: int) -> Frame:
        path = self.files[index]
        points, keep = finite_points(read_points(path), path)
        try:
            number = frame_number(path)
        except DataError:
            number = index
        return Frame(Scan(points=points, pose=np.eye(4), timestamp=index * 0.1, sequence=self.id, frame=number,
                          source=os.fspath(path)), kept=keep)


class FolderDataset(Dataset):
    """Unlabelled scans in one folder, for prediction only."""

    format = "folder"
    description = "a folder of .bin / .pcd / .ply scans, or with them in velodyne/ (unlabelled)"

    def __init__(self, root: "str | os.PathLike[str]", classes: str | None = None):
        super().__init__(root, classes)
        self._classes = get_class_set(classes) if classes else OBJECTS
        folder = scan_folder(self.root)
        self.files = list_frames(folder, SCAN_SUFFIXES)
        if not self.files:
            raise DataError(folder, "no .bin / .pcd / .ply scan files")
        self.seq_id = self.root.resolve().name or "scans"

    @classmethod
    def detect(cls, root: Path) -> bool:
        return bool(list_frames(scan_folder(root), SCAN_SUFFIXES))

    @property
    def classes(self) -> ClassSet:
        return self._classes

    @property
    def sequences(self) -> list[str]:
        return [self.seq_id]

    def sequence(self, seq_id: str) -> FolderSequence:
        if seq_id != self.seq_id:
            raise DataError(self.root, f"no sequence {seq_id!r}; the folder is the one sequence {self.seq_id!r}")
        return FolderSequence(self.seq_id, self.files)
