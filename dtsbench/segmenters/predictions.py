"""``--segmenter predictions``: a network's outputs on disk, read back scan by scan.

``path=DIR`` holds one file a scan in the layout ``dtsbench evaluate --save-probabilities DIR``
writes: ``DIR/sequences/SEQ/probabilities/FRAME.npz`` with ``probs`` (N, C) (any float type, rows
summing to 1) and ``classes`` (the C class names). So one run of a network feeds any number of
fuser experiments (``dtsbench sweep`` replays its recording this way).

Every mismatch is one line naming the file: a missing scan, a file that is not such an archive,
a row count other than the scan's points, a class list other than the run's, probabilities that
are not finite, negative or do not sum to 1.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dtsbench.errors import DataError
from dtsbench.labels import ClassSet, class_set_of
from dtsbench.scan import Scan

SUM_TOLERANCE = 1e-2
"""How far a row may sum from 1 (float16 storage rounds each entry to about 1e-3)."""


class PredictionsSegmenter:
    """Per-scan probabilities read from ``path`` (see the module docstring).

    path     the folder (``--segmenter-opt path=DIR``)
    classes  the class set's name, when the folder's files are to be checked against one; left
             out, the class list of the folder's first file (None when it holds none yet: the
             data's class set is taken, as the oracle does)
    """

    name = "predictions"
    stateless = True   # a scan's output is its file: copies may read scans at once

    def __init__(self, path: "str | os.PathLike[str]", classes: str | None = None):
        self.root = Path(path)
        if not self.root.is_dir():
            raise DataError(self.root, "no such predictions folder (write one with "
                                       "dtsbench evaluate --save-probabilities DIR)")
        self.classes: ClassSet | None = None
        first = next(iter(sorted(self.root.glob("sequences/*/probabilities/*.npz"))), None)
        if classes is not None:
            from dtsbench.labels import get_class_set

            self.classes = get_class_set(str(classes))
        elif first is not None:
            self.classes = class_set_of(tuple(str(n) for n in self._read(first)[1]))

    def reset(self) -> None:
        pass

    def path(self, scan: Scan) -> Path:
        return self.root / "sequences" / scan.sequence / "probabilities" / f"{scan.stem}.npz"

    @staticmethod
    def _read(path: Path) -> tuple[np.ndarray, np.ndarray]:
        try:
            with np.load(path, allow_pickle=False) as z:
                return z["probs"], z["classes"]
        except FileNotFoundError:
            raise DataError(path, "no predictions for this scan") from None
        except (OSError, ValueError, KeyError) as exc:
            raise DataError(path, f"not a probabilities file (.npz with probs and classes): "
                                  f"{' '.join(str(exc).split())}") from None

    def predict(self, scan: Scan) -> np.ndarray:
        path = self.path(scan)
        probs, names = self._read(path)
        want = tuple(self.classes.names) if self.classes is not None else None
        if want is not None and tuple(str(n) for n in names) != want:
            raise DataError(path, f"holds probabilities of classes {', '.join(map(str, names))}; "
                                  f"the run scores {', '.join(want)}")
        if probs.ndim != 2 or probs.shape[0] != len(scan) or not np.issubdtype(probs.dtype, np.floating):
            raise DataError(path, f"holds a {probs.dtype} array of shape {probs.shape}; the scan has "
                                  f"{len(scan)} points and {len(names)} classes")
        probs = probs.astype(np.float32)
        if probs.size:
            if not np.isfinite(probs).all():
                raise DataError(path, "holds probabilities that are not finite")
            if probs.min() < 0:
                raise DataError(path, "holds negative probabilities")
            off = np.abs(probs.sum(axis=1) - 1.0).max()
            if off > SUM_TOLERANCE:
                raise DataError(path, f"holds rows that do not sum to 1 (off by up to {off:.3g})")
        return probs
