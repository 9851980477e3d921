"""Class sets and label maps: which class ids a benchmark scores, their names and colours.

Every class set numbers its classes 0..C-1. One id, ``IGNORE`` (-1), marks ground truth that is
not scored (unlabelled points, KITTI's DontCare / Van / ... boxes, points outside the labelled
field of view); it is dropped from the confusion matrix, as SemanticKITTI does.
Label maps from on-disk ids to these ids are data: YAML files in ``dtsbench/data/``.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np
import yaml

from dtsbench.errors import DtsbenchError

IGNORE = -1
"""The one ignore id of every class set: ground truth with this id is not scored."""

# The paper's colours: car green, pedestrian orange, cyclist blue (background grey).
OBJECT_COLORS = {
    "background": (0.78, 0.78, 0.78),
    "car": (0.10, 0.70, 0.20),
    "pedestrian": (1.00, 0.55, 0.00),
    "cyclist": (0.15, 0.35, 0.95),
}


@dataclass(frozen=True)
class ClassSet:
    """A named, ordered list of classes; class id i is ``names[i]``."""

    name: str
    names: tuple[str, ...]
    colors: tuple[tuple[float, float, float], ...]

    def __len__(self) -> int:
        return len(self.names)

    @property
    def num_classes(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def color_array(self) -> np.ndarray:
        """(C, 3) float colours in [0, 1], for figures."""
        return np.asarray(self.colors, dtype=np.float64)


OBJECTS = ClassSet(
    name="objects",
    names=("background", "car", "pedestrian", "cyclist"),
    colors=tuple(OBJECT_COLORS[n] for n in ("background", "car", "pedestrian", "cyclist")),
)
"""The paper's 4-class task: background, car, pedestrian, cyclist (scored on classes 1..3)."""


@lru_cache(maxsize=None)
def load_yaml(name: str) -> dict:
    """Load a shipped label-map YAML (``dtsbench/data/<name>.yaml``)."""
    text = resources.files("dtsbench.data").joinpath(f"{name}.yaml").read_text()
    return yaml.safe_load(text)


def _semantic_kitti_19() -> ClassSet:
    """The official 19-class task of SemanticKITTI, numbered 0..18 (its learning id - 1), with
    the names and colours of its label map (``dtsbench/data/semantic-kitti.yaml``)."""
    cfg = load_yaml("semantic-kitti")
    inv = cfg["learning_map_inv"]
    ids = sorted(k for k in inv if k != 0)
    names = tuple(cfg["labels"][inv[k]] for k in ids)
    colors = tuple(tuple(c / 255.0 for c in reversed(cfg["color_map"][inv[k]])) for k in ids)  # BGR -> RGB
    return ClassSet(name="semantic-kitti-19", names=names, colors=colors)


SEMANTIC_KITTI_19 = _semantic_kitti_19()
"""SemanticKITTI's 19 classes (car, bicycle, ..., traffic-sign), as its benchmark scores them."""

_REGISTRY: dict[str, ClassSet] = {"objects": OBJECTS, SEMANTIC_KITTI_19.name: SEMANTIC_KITTI_19}


def get_class_set(name: str) -> ClassSet:
    """A class set by name ("objects", "semantic-kitti-19", ...)."""
    if name not in _REGISTRY:
        raise DtsbenchError(f"unknown class set {name!r}; known: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name]


def class_set_of(names: tuple[str, ...], name: str = "custom") -> ClassSet:
    """The registered class set with these class names in this order, else a new one called
    ``name`` (grey, but background's colour where it has one)."""
    names = tuple(str(n) for n in names)
    for cs in _REGISTRY.values():
        if cs.names == names:
            return cs
    grey = (0.5, 0.5, 0.5)
    return ClassSet(name=name, names=names, colors=tuple(OBJECT_COLORS.get(n, grey) for n in names))
