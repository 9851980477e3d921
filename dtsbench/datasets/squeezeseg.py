"""SqueezeSeg range-image set reader: one ``.npy`` per scan, 64 x 512 x 6 float32.

``*.npy`` files in the root or ``lidar_2d/``, named ``<drive>_<frame>.npy``; a drive is a sequence.
Channels x, y, z, intensity, range, label; a scan is the pixels with range > 0 in row-major order.
Labels through ``dtsbench/data/squeezeseg.yaml`` (0 background, 1 car, 2 pedestrian, 3 cyclist; any
other value is refused); no instances, no poses (identity), timestamps frame * 0.1 s.
``split=NAME`` keeps the scans listed in ``ImageSet/NAME.txt`` (beside ``lidar_2d/``); a missing list is refused.
"""
from __future__ import annotations

import os
import re
from functools import lru_cache
from pathlib import Path

import numpy as np

from dtsbench.datasets.base import Dataset, Frame, Sequence
from dtsbench.datasets.io import finite_points, read_npy
from dtsbench.errors import DataError
from dtsbench.labels import IGNORE, OBJECTS, load_yaml
from dtsbench.scan import Scan

_NAME = re.compile(r"^(?P<drive>.+)_(?P<frame>\d+)$")


@lru_cache(maxsize=None)
def label_lut() -> np.ndarray:
    """Label channel value -> OBJECTS id (values outside the map -> a sentinel checked by the reader)."""
    lut = np.full(256, -2, dtype=np.int64)
    for value, name in load_yaml("squeezeseg")["labels"].items():
        lut[int(value)] = IGNORE if name == "ignore" else OBJECTS.index(name)
    lut.setflags(write=False)
    return lut


def read_npy_scan(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 4) float32, labels (N,) int64) of one SqueezeSeg ``.npy``."""
    arr = read_npy(path, "scan file")
    if arr.ndim != 3 or arr.shape[2] != 6:
        raise DataError(path, f"array of shape {arr.shape}, expected (64, 512, 6): x y z intensity range label")
    pix = arr.reshape(-1, 6)
    with np.errstate(invalid="ignore"):
        pix = pix[pix[:, 4] > 0]
    raw = pix[:, 5]
    ok = np.isfinite(raw) & (raw >= 0) & (raw < 256) & (raw == np.round(raw))
    lab = np.full(raw.shape[0], -2, dtype=np.int64)
    lab[ok] = label_lut()[raw[ok].astype(np.int64)]
    if (lab == -2).any():
        bad = float(raw[lab == -2][0])
        raise DataError(path, f"label value {bad!r} is not one of {sorted(load_yaml('squeezeseg')['labels'])}")
    return np.ascontiguousarray(pix[:, :4], dtype=np.float32), lab


class SqueezeSegSequence(Sequence):
    """The frames of one drive."""

    def __init__(self, drive: str, files: list[tuple[int, Path]]):
        self.id = drive
        self.files = sorted(files)

    def __len__(self) -> int:
        return len(self.files)

    def frame(self, index: int) -> Frame:
        number, path = self.files[index]
        points, labels = read_npy_scan(path)
        points, keep = finite_points(points, path)
        if keep is not None:
            labels = labels[keep]
        return Frame(Scan(points=points, pose=np.eye(4), timestamp=number * 0.1, sequence=self.id, frame=number,
                          source=os.fspath(path)), labels, kept=keep)


def _npy_folder(root: Path) -> Path:
    return root / "lidar_2d" if (root / "lidar_2d").is_dir() else root


def image_set(root: Path, split: str) -> set[str]:
    """The file stems of ``ImageSet/<split>.txt`` beside ``lidar_2d/`` (in ``root`` or its parent)."""
    lists = [d / "ImageSet" / f"{split}.txt" for d in (root, root.parent)]
    path = next((p for p in lists if p.is_file()), lists[0])
    try:
        return {line.strip() for line in path.read_text(encoding="utf-8").splitlines() if line.strip()}
    except FileNotFoundError:
        raise DataError(path, f"no ImageSet list {split!r}: download the SqueezeSeg ImageSet lists "
                              "(data/ImageSet/ of github.com/BichenWuUCB/SqueezeSeg) next to lidar_2d/") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(path, f"cannot read the ImageSet list ({exc})") from None


class SqueezeSegDataset(Dataset):
    """The SqueezeSeg / DBLiDARNet front-view range images (car, pedestrian, cyclist)."""

    format = "squeezeseg"
    scored_field = "camera"
    classes = OBJECTS
    description = "*.npy range images 64x512x6 named <drive>_<frame>.npy, or in lidar_2d/ (SqueezeSeg)"

    def __init__(self, root: "str | os.PathLike[str]", classes: str | None = None, split: str | None = None):
        super().__init__(root, classes)
        if classes not in (None, "objects"):
            raise DataError(self.root, f"the SqueezeSeg set offers the class set 'objects' only, not {classes!r}")
        folder = _npy_folder(self.root)
        drives: dict[str, list[tuple[int, Path]]] = {}
        files = list(folder.glob("*.npy"))
        if split is not None:
            listed = image_set(self.root, split)
            files = [p for p in files if p.stem in listed]
        for p in files:
            m = _NAME.match(p.stem)
            if m is None:
                raise DataError(p, "file name is not <drive>_<frame>.npy")
            drives.setdefault(m["drive"], []).append((int(m["frame"]), p))
        if not drives:
            raise DataError(folder, "no .npy range images")
        self._drives = {d: drives[d] for d in sorted(drives)}

    @classmethod
    def detect(cls, root: Path) -> bool:
        return any(True for _ in _npy_folder(root).glob("*.npy"))

    @property
    def sequences(self) -> list[str]:
        return list(self._drives)

    def sequence(self, seq_id: str) -> SqueezeSegSequence:
        if seq_id not in self._drives:
            raise DataError(self.root, f"no drive {seq_id!r}; drives: {', '.join(self._drives)}")
        return SqueezeSegSequence(seq_id, self._drives[seq_id])
