"""The reader interface every format implements, and ``open_dataset`` that picks one by layout."""
from __future__ import annotations

import inspect
import os
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Iterator, Mapping

import numpy as np

from dtsbench import plugins
from dtsbench.errors import DataError
from dtsbench.labels import ClassSet
from dtsbench.scan import Scan


@dataclass(frozen=True, eq=False)
class Frame:
    """A scan with the ground truth that travels beside it (never handed to an agent).

    labels     (N,) int64 class ids of the data set's class set, IGNORE (-1) where not scored; None
               without ground truth.
    instances  (N,) int64 instance ids (0 = none), or None.
    kept       (M,) bool over the M points of the source file: which are the scan's N (the others had
               non-finite coordinates); None when all were kept. A prediction file has M labels.
    """

    scan: Scan
    labels: np.ndarray | None = None
    instances: np.ndarray | None = None
    kept: np.ndarray | None = None


class Sequence(ABC):
    """One sequence of a data set, read lazily scan by scan (never loaded whole)."""

    id: str

    @abstractmethod
    def __len__(self) -> int: ...

    @abstractmethod
    def frame(self, index: int) -> Frame:
        """The index-th frame (0-based position in the sequence, not the file number)."""

    @property
    def has_labels(self) -> bool:
        """Whether any frame of this sequence has ground truth."""
        return True

    def frames(self) -> Iterator[Frame]:
        return (self.frame(i) for i in range(len(self)))

    def __iter__(self) -> Iterator[tuple[Scan, np.ndarray | None]]:
        return ((f.scan, f.labels) for f in self.frames())


class Dataset(ABC):
    """A data set on disk: a format, a class set and named sequences."""

    format: ClassVar[str]          # entry-point name, e.g. "kitti_tracking"
    description: ClassVar[str]     # one line, shown when no layout matches
    # Which points can carry ground truth: "full" (any) or "camera" (those in the left camera's image)
    scored_field: ClassVar[str] = "full"

    def __init__(self, root: str | os.PathLike[str], classes: str | None = None):
        self.root = Path(root)

    @classmethod
    @abstractmethod
    def detect(cls, root: Path) -> bool:
        """Whether ``root`` is laid out in this format (cheap: looks at names only)."""

    @property
    @abstractmethod
    def classes(self) -> ClassSet: ...

    @property
    @abstractmethod
    def sequences(self) -> list[str]: ...

    @abstractmethod
    def sequence(self, seq_id: str) -> Sequence: ...

    def __iter__(self) -> Iterator[Sequence]:
        return (self.sequence(s) for s in self.sequences)


def open_dataset(
    path: str | os.PathLike[str], format: str | None = None, classes: str | None = None,
    options: Mapping[str, Any] | None = None,
) -> Dataset:
    """Open a data set folder, choosing the reader from its layout (or ``format`` by name).

    ``classes`` picks the class set where a format offers several (SemanticKITTI: "objects" or
    "semantic-kitti-19"). ``options``: the reader's own keyword options (a ROS bag's ``topic`` and
    ``fixed_frame``); None values are left out, one the reader does not take is refused in one line.
    """
    opts = {k: v for k, v in (options or {}).items() if v is not None}
    root = Path(path)
    cls = _reader(root, format)
    unknown = [k for k in opts if k not in inspect.signature(cls).parameters]
    if unknown:
        flags = ", ".join("--" + k.replace("_", "-") for k in unknown)
        raise DataError(root, f"{flags}: not an option of the {cls.format} reader (ROS bags take them)")
    return cls(root, classes=classes, **opts)


def _reader(root: Path, format: str | None) -> type:
    """The reader class for ``root``: ``format``'s, else the first whose layout matches."""
    if not root.exists():
        raise DataError(root, "no such file or folder")
    readers = plugins.available("datasets")
    if not root.is_dir():
        for name in ([format] if format is not None else sorted(readers)):
            cls = plugins.load("datasets", name)
            if getattr(cls, "accepts_files", False) and (format is not None or cls.detect(root)):
                return cls
        raise DataError(root, "not a folder: give the data set's root folder")
    if format is not None:
        return plugins.load("datasets", format)
    looked = []
    for name in sorted(readers, key=lambda n: (n == "folder", n)):  # the plain folder of scans last
        cls = plugins.load("datasets", name)
        looked.append(f"{name} ({cls.description})")
        if cls.detect(root):
            return cls
    if not any(root.iterdir()):
        raise DataError(root, "the folder is empty")
    raise DataError(root, "no known data set layout; looked for: " + "; ".join(looked))
