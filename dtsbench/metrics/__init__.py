"""Scores: the IoU confusion matrix (``confusion``), temporal consistency (``consistency``) and
latency-aware streaming IoU (``streaming``).

A metric takes labels, ground truth and (for streaming IoU) what the streaming clock had ready
in time, and imports nothing above it: no agent, no evaluation loop, no CLI
(``tests/test_layout.py`` checks). The evaluation loop (``dtsbench.evaluation``) runs the clock
and calls the per-fuser scorers scan by scan through its ``Scorer`` protocol
(``dtsbench.evaluation.loop``).
"""
from __future__ import annotations

from dtsbench.metrics import consistency as _consistency
from dtsbench.metrics import streaming as _streaming
from dtsbench.metrics.confusion import ConfusionMatrix, scored_classes

__all__ = ["ConfusionMatrix", "scored_classes"]

for _mod in (_consistency, _streaming):
    for _sym in _mod.__all__:
        globals()[_sym] = getattr(_mod, _sym)
        __all__.append(_sym)
