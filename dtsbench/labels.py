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


_REGISTRY: dict[str, ClassSet] = {"objects": OBJECTS}


def register_class_set(cs: ClassSet) -> ClassSet:
    _REGISTRY[cs.name] = cs
    return cs


def get_class_set(name: str) -> ClassSet:
    """A class set by name ("objects", "semantic-kitti-19", ...)."""
    if name not in _REGISTRY and name == "semantic-kitti-19":
        # Registered lazily from the shipped SemanticKITTI YAML.
        from dtsbench.datasets import semantic_kitti  # noqa: F401  (registers on import)
    try:
        return _REGISTRY[name]
    except KeyError:
        from dtsbench.errors import DtsbenchError

        raise DtsbenchError(
            f"unknown class set {name!r}; known: {', '.join(sorted(_REGISTRY))}"
        ) from None
