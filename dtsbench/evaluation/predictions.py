"""Predictions on disk: each scan's labels as a ``.label`` file in the data's own ids (``--save-predictions``)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from dtsbench.datasets.base import Dataset


def _frame_stem(scan, index: int) -> str:
    if scan.source:
        stem = Path(scan.source).stem
        if stem.isdigit():
            return stem
    return f"{index:06d}"


def prediction_writer(dataset: Dataset, root: Path, fuser: str | None) -> "PredictionWriter":
    return PredictionWriter(dataset, root if fuser is None else root / fuser)


class PredictionWriter:
    """Writes each scan's labels as one little-endian uint32 per point, in the data's own ids.

    SemanticKITTI: ``sequences/NN/predictions/FFFFFF.label`` with the original SemanticKITTI ids
    (the layout its benchmark accepts): the 19-class task through the label map's inverse
    (``semantic-kitti.yaml``); the objects reduction through the inverse of the shipped API
    config ``dtsbench/data/semantic-kitti-objects-api.yaml``: background 40, car 10, pedestrian 30
    (person), cyclist 31 (bicyclist), which ``evaluate_semantics.py --datacfg`` that file scores.
    Every other format (KITTI tracking, the simulator, SqueezeSeg, folders):
    ``SSSS/FFFFFF.label`` in the class set's ids (the simulator's exact-label format, no instance).
    """

    def __init__(self, dataset: Dataset, root: Path):
        self.root = Path(root)
        self.semantic_kitti = getattr(dataset, "format", "") == "semantic_kitti"
        self.inverse = None
        if self.semantic_kitti:
            self.inverse = self._inverse_map(dataset)

    @classmethod
    def _inverse_map(cls, dataset: Dataset) -> np.ndarray:
        cs = dataset.classes
        inv = getattr(dataset, "inverse_label_map", None)
        if inv is not None:
            return np.asarray(inv() if callable(inv) else inv, dtype=np.uint32)
        from dtsbench.labels import load_yaml

        if tuple(cs.names) == ("background", "car", "pedestrian", "cyclist"):
            # the API config's learning ids are the OBJECTS ids + 1 (0 is its unlabeled)
            api = {int(k): int(v) for k, v in load_yaml("semantic-kitti-objects-api")["learning_map_inv"].items()}
            return np.asarray([api[i + 1] for i in range(cs.num_classes)], dtype=np.uint32)
        cfg = load_yaml("semantic-kitti")
        inv_map = {int(k): int(v) for k, v in cfg["learning_map_inv"].items()}
        # learning_map_inv numbers the 19 classes 1..19 (0 is unlabeled); ours are 0..18.
        offset = 1 if len(inv_map) == cs.num_classes + 1 else 0
        return np.asarray([inv_map[i + offset] for i in range(cs.num_classes)], dtype=np.uint32)

    def path(self, scan, index: int) -> Path:
        stem = _frame_stem(scan, index)
        if self.semantic_kitti:
            return self.root / "sequences" / scan.sequence / "predictions" / f"{stem}.label"
        return self.root / scan.sequence / f"{stem}.label"

    @property
    def dropped_id(self) -> int:
        """The id written for a point the reader dropped (non-finite coordinates): SemanticKITTI's
        0 (unlabeled); 0xFFFF (the ignore id of dtsbench's .label files) in the other formats."""
        return 0 if self.semantic_kitti else 0xFFFF

    def write(self, scan, index: int, labels: np.ndarray, kept: np.ndarray | None = None) -> Path:
        """Write ``labels`` (N,) of ``scan``; ``kept`` (the Frame's mask over the source file's
        points) spreads them back over every point of the file, a dropped point getting
        ``dropped_id``: a prediction file has exactly as many entries as its ``.bin`` has points."""
        from dtsbench.atomic import atomic_write_bytes

        ids = labels.astype(np.uint32)
        if self.inverse is not None:
            ids = self.inverse[labels]
        if kept is not None:
            full = np.full(len(kept), self.dropped_id, dtype=np.uint32)
            full[kept] = ids
            ids = full
        p = self.path(scan, index)
        atomic_write_bytes(p, ids.astype("<u4").tobytes())
        return p

