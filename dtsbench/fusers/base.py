"""The Fuser protocol: any class with ``reset()`` and ``update(scan, probs) -> probs`` is a fuser."""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from dtsbench.scan import Scan


@runtime_checkable
class Fuser(Protocol):
    """A temporal fuser.

    ``reset()``               forget everything: a new sequence starts.
    ``update(scan, probs)``   probs is the segmenter's (N, C) float32 output for ``scan``;
                              return (N, C) fused scores for the same points (the agent takes the
                              arg-max as the label). Called once per scan, in order.
    Options come as keyword arguments of the constructor (``--fuser-opt key=value``).
    """

    def reset(self) -> None: ...

    def update(self, scan: Scan, probs: np.ndarray) -> np.ndarray: ...
