"""Predictions on disk: each scan's labels as ``.label`` files in the data's own ids
(``--save-predictions``) and its segmenter probabilities as ``.npz`` files (``--save-probabilities``).

Both are sinks of the scan loop, one file a scan written atomically; the layouts are in ``docs/getting-started.md``.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from dtsbench.datasets.base import Dataset
from dtsbench.errors import OutputError
from dtsbench.labels import load_yaml
from dtsbench.runtime.atomic import atomic_write_bytes


class PredictionWriter:
    """Writes each scan's labels as one little-endian uint32 per point, in the data's own ids
    (SemanticKITTI: its original ids, ``sequences/NN/predictions/FFFFFF.label``; else ``SSSS/FFFFFF.label``)."""

    def __init__(self, dataset: Dataset, root: Path):
        self.root = Path(root)
        self.semantic_kitti = getattr(dataset, "format", "") == "semantic_kitti"
        self.inverse = _inverse_map(dataset) if self.semantic_kitti else None

    def folder(self, sequence: str) -> Path:
        return self.root / "sequences" / sequence / "predictions" if self.semantic_kitti else self.root / sequence

    def path(self, scan) -> Path:
        return self.folder(scan.sequence) / f"{scan.stem}.label"

    def write(self, scan, labels: np.ndarray, kept: np.ndarray | None = None) -> Path:
        """Write ``labels`` (N,) of ``scan``; ``kept`` (the Frame's mask over the source file's
        points) spreads them back over every point of the file, a point the reader dropped getting
        SemanticKITTI's 0 (unlabeled), else 0xFFFF (the ignore id of dtsbench's .label files)."""
        ids = labels.astype(np.uint32) if self.inverse is None else self.inverse[labels]
        if kept is not None:
            full = np.full(len(kept), 0 if self.semantic_kitti else 0xFFFF, dtype=np.uint32)
            full[kept] = ids
            ids = full
        return atomic_write_bytes(self.path(scan), ids.astype("<u4").tobytes())


def _inverse_map(dataset: Dataset) -> np.ndarray:
    """Class id -> SemanticKITTI id of a SemanticKITTI data set's class set (OBJECTS or its 19 classes)."""
    cs = dataset.classes
    objects = tuple(cs.names) == ("background", "car", "pedestrian", "cyclist")
    config = load_yaml("semantic-kitti-objects-api" if objects else "semantic-kitti")
    # learning_map_inv numbers our classes 0..C-1 as 1..C (its 0 is unlabeled)
    inv = {int(k): int(v) for k, v in config["learning_map_inv"].items()}
    return np.asarray([inv[i + 1] for i in range(cs.num_classes)], dtype=np.uint32)


class LabelFiles:
    """Each fuser's labels of every scan as ``.label`` files under ``root`` (one sub-folder per
    fuser when there are several), through ``PredictionWriter``."""

    def __init__(self, dataset: Dataset, root: Path, fusers: list[str]):
        self.writers = {f: PredictionWriter(dataset, Path(root) / f if len(fusers) > 1 else root) for f in fusers}

    def resume(self, done: list[str], todo: list[str]) -> None:
        """Refuse a resumed run whose finished sequences have no predictions here: they would never be written."""
        for w in self.writers.values():
            _refuse_missing(w.root, [s for s in done if not any(w.folder(s).glob("*.label"))], "--save-predictions")

    def reset(self, sequence, classes, fusers) -> None:
        pass

    def update(self, out) -> None:
        for f, w in self.writers.items():
            w.write(out.scan, out.step.labels[f], kept=out.frame.kept)


PROBABILITY_DTYPE = np.float16
"""What ``--save-probabilities`` stores: half precision is ample for a probability."""


def to_float16(probs: np.ndarray) -> np.ndarray:
    """``probs`` in ``PROBABILITY_DTYPE`` with every row's arg-max kept: where rounding made a
    tie or swapped the largest two, the original arg-max is raised one step above the row's max."""
    p = np.asarray(probs)
    q = p.astype(PROBABILITY_DTYPE)
    if q.size:
        want = p.argmax(axis=1)
        rows = np.flatnonzero(q.argmax(axis=1) != want)
        q[rows, want[rows]] = np.nextafter(q[rows].max(axis=1), PROBABILITY_DTYPE(np.inf))
    return q


def probability_path(root: Path, sequence: str, stem: str) -> Path:
    """``ROOT/sequences/SEQ/probabilities/STEM.npz``: one file a scan."""
    return Path(root) / "sequences" / sequence / "probabilities" / f"{stem}.npz"


class ProbabilityFiles:
    """The segmenter's (N, C) probabilities of every scan as ``.npz`` files (``probability_path``): arrays
    ``probs`` (``to_float16``, compressed) and ``classes``; the predictions segmenter reads them back."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def resume(self, done: list[str], todo: list[str]) -> None:
        """As ``LabelFiles.resume``: the finished sequences' files must be here already."""
        _refuse_missing(self.root, [s for s in done if not any(probability_path(self.root, s, "x").parent.glob("*.npz"))],
                        "--save-probabilities")

    def reset(self, sequence, classes, fusers) -> None:
        self._names = np.asarray(list(classes.names))

    def update(self, out) -> None:
        buf = io.BytesIO()
        np.savez_compressed(buf, probs=to_float16(out.step.probs), classes=self._names)
        path = probability_path(self.root, out.scan.sequence, out.scan.stem)
        try:   # atomic: a full disk leaves the old file or none, never half of one
            atomic_write_bytes(path, buf.getvalue())
        except OSError as exc:
            raise OutputError(path, f"cannot be written ({exc.strerror or exc}); the finished sequences' "
                                    "files and results are kept: rerun with the same --out to go on") from None


def _refuse_missing(root: Path, missing: list[str], flag: str) -> None:
    if missing:
        raise OutputError(root, f"has no files of sequence(s) {', '.join(missing)}, which finished in an earlier "
                                f"run into this --out (without {flag} there): they would never be written; give "
                                "a new --out to compute them again")
