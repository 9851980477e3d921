"""``--segmenter predictions``: a network's outputs on disk, read back scan by scan.

``path=DIR`` holds one file a scan, looked for in this order (docs/predictions.md has the layouts):
``DIR/sequences/SEQ/probabilities/FRAME.npz`` (``probs`` (N, C), ``classes``), SemanticKITTI
``DIR/sequences/SEQ/predictions/FRAME.label`` (raw ids through the run's label map) or
``DIR/SEQ/FRAME.label`` (the class set's own ids, 0xFFFF none). Hard labels become probabilities
through ``confidence=P`` or ``confusion=RESULTS.json`` (row j: P(true | predicted j), add-one
smoothed); an id the map knows but does not score gets the uniform row. Every mismatch is one line
naming the file.
"""
from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np

from dtsbench.errors import DataError, DtsbenchError
from dtsbench.labels import ClassSet, class_set_of, get_class_set
from dtsbench.scan import Scan

SUM_TOLERANCE = 1e-2
"""How far a row may sum from 1 (float16 storage rounds each entry to about 1e-3)."""
NO_LABEL = 0xFFFF
"""The id of a point without a label in the plain (non-SemanticKITTI) ``.label`` layout."""


class PredictionsSegmenter:
    """Per-scan probabilities or hard labels read from ``path`` (see the module docstring).

    path        the folder (``--segmenter-opt path=DIR``)
    classes     the class set's name, when the folder's files are to be checked against one; left
                out, the class list of the folder's first probabilities file, else the data's
    confidence  hard labels: the probability given to the predicted class
    confusion   hard labels: a results.json whose ``none`` total's confusion matrix is the likelihood
    """

    name = "predictions"
    stateless = True   # a scan's output is its file: copies may read scans at once

    def __init__(self, path: "str | os.PathLike[str]", classes: str | None = None,
                 confidence: float | str | None = None, confusion: "str | os.PathLike[str] | None" = None):
        self.root = Path(path)
        if not self.root.is_dir():
            raise DataError(self.root, "no such predictions folder (write one with "
                                       "dtsbench evaluate --save-probabilities DIR)")
        self.classes: ClassSet | None = None
        first = next(iter(sorted(self.root.glob("sequences/*/probabilities/*.npz"))), None)
        self.kitti = first is None and any(self.root.glob("sequences/*/predictions/*.label"))
        self.labels = self.kitti or (first is None and any(self.root.glob("*/*.label")))
        if classes is not None:
            self.classes = get_class_set(str(classes))
        elif first is not None:
            self.classes = class_set_of(tuple(str(n) for n in self._read(first)[1]))
        if confidence is not None and confusion is not None:
            raise DtsbenchError("predictions: give confidence= or confusion=, not both")
        if self.labels and confidence is None and confusion is None:
            raise DataError(self.root, "holds hard labels: give their likelihood, --segmenter-opt confidence=P "
                                       "(e.g. 0.9) or confusion=RESULTS.json of a labelled run (docs/predictions.md)")
        self.confidence = None if confidence is None else float(confidence)
        if self.confidence is not None and not 0.0 < self.confidence < 1.0:
            raise DtsbenchError(f"predictions: confidence={confidence} must lie strictly between 0 and 1")
        self.confusion = None if confusion is None else Path(confusion)
        self._table: tuple[str, np.ndarray] | None = None

    def reset(self) -> None:
        pass

    def path(self, scan: Scan) -> Path:
        if self.kitti:
            return self.root / "sequences" / scan.sequence / "predictions" / f"{scan.stem}.label"
        if self.labels:
            return self.root / scan.sequence / f"{scan.stem}.label"
        return self.root / "sequences" / scan.sequence / "probabilities" / f"{scan.stem}.npz"

    @staticmethod
    def _read(path: Path) -> tuple[np.ndarray, np.ndarray]:
        try:
            with np.load(path, allow_pickle=False) as z:
                return z["probs"], z["classes"]
        except FileNotFoundError:
            raise DataError(path, "no predictions for this scan") from None
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise DataError(path, f"not a probabilities file (.npz with probs and classes; truncated?): "
                                  f"{' '.join(str(exc).split())}") from None

    def predict(self, scan: Scan) -> np.ndarray:
        path = self.path(scan)
        if self.labels:
            return self._from_labels(path, scan)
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

    def _from_labels(self, path: Path, scan: Scan) -> np.ndarray:
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise DataError(path, "no predictions for this scan") from None
        except OSError as exc:
            raise DataError(path, f"cannot be read ({exc.strerror or exc})") from None
        if len(data) % 4:
            raise DataError(path, f"is truncated or not uint32 labels: {len(data)} bytes is not a multiple of 4")
        raw = np.frombuffer(data, "<u4")
        if len(raw) != len(scan):
            keep = _finite_mask(scan, len(raw))
            if keep is None:
                raise DataError(path, f"holds {len(raw)} uint32 labels; the scan has {len(scan)} points "
                                      "(truncated, or not one uint32 a point)")
            raw = raw[keep]
        cs = self.classes
        table = self._likelihood(cs)
        if self.kitti:
            from dtsbench.datasets.semantic_kitti import known_raw_ids, label_lut
            sem = (raw & 0xFFFF).astype(np.int64)
            bad = ~known_raw_ids()[sem]
            ids = label_lut(cs.name)[sem] if cs.name in ("objects", "semantic-kitti-19") else None
            if ids is None:
                raise DataError(path, f"SemanticKITTI ids have no map to class set {cs.name!r}")
        else:
            ids = raw.astype(np.int64)
            bad = (ids >= cs.num_classes) & (ids != NO_LABEL)
        if bad.any():
            shown = ", ".join(str(int(i)) for i in np.unique(raw[bad])[:5])
            raise DataError(path, f"{int(bad.sum())} labels have ids outside the label map ({shown})")
        ids = np.where((ids < 0) | (ids >= cs.num_classes), cs.num_classes, ids)  # unscored -> uniform row
        return table[ids]

    def _likelihood(self, cs: ClassSet) -> np.ndarray:
        """(C + 1, C) float32: row j the probabilities of a point labelled j; row C uniform."""
        if self._table is not None and self._table[0] == cs.names:
            return self._table[1]
        c = cs.num_classes
        if self.confusion is not None:
            m = _confusion_of(self.confusion, cs).astype(np.float64) + 1.0
            rows = (m / m.sum(axis=0, keepdims=True)).T   # row j: column j normalised = P(true | pred j)
        else:
            p = self.confidence
            rows = np.full((c, c), (1.0 - p) / max(c - 1, 1))
            np.fill_diagonal(rows, p)
        table = np.vstack([rows, np.full((1, c), 1.0 / c)]).astype(np.float32)
        self._table = (cs.names, table)
        return table


def _finite_mask(scan: Scan, n: int) -> np.ndarray | None:
    """The scan's finite points among the ``n`` of its source ``.bin`` (as the reader kept them),
    or None when the source is no such file."""
    src = scan.source
    if not src or not str(src).endswith(".bin") or not os.path.isfile(src) or os.path.getsize(src) != 16 * n:
        return None
    keep = np.isfinite(np.fromfile(src, "<f4").reshape(-1, 4)).all(axis=1)
    return keep if int(keep.sum()) == len(scan) else None


def _confusion_of(path: Path, cs: ClassSet) -> np.ndarray:
    """The confusion matrix (rows truth) of the ``none`` total (else the first) of a results.json."""
    try:
        res = json.loads(path.read_text())
        totals = res["totals"]
        rec = next((t for t in totals if t["fuser"] == "none"), totals[0])
        names, m = tuple(res["class_names"]), np.asarray(rec["confusion"], dtype=np.float64)
    except FileNotFoundError:
        raise DataError(path, "no such confusion file (a dtsbench results.json of a labelled run)") from None
    except (OSError, ValueError, KeyError, IndexError, TypeError) as exc:
        raise DataError(path, f"not a dtsbench results.json with a confusion matrix ({type(exc).__name__}: {exc})") from None
    if names != tuple(cs.names) or m.shape != (cs.num_classes,) * 2:
        raise DataError(path, f"holds a confusion matrix of classes {', '.join(names)}; the run scores "
                              f"{', '.join(cs.names)}")
    if not np.isfinite(m).all() or (m < 0).any():
        raise DataError(path, "holds a confusion matrix with negative or non-finite counts")
    return m
