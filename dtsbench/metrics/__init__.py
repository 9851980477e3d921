"""Scores, each with update / compute / merge: IoU (``confusion``), temporal consistency (``consistency``),
latency-aware streaming IoU (``streaming``). No metric imports the agent, the evaluation or the CLI."""
from __future__ import annotations

from dtsbench.metrics import consistency as _consistency
from dtsbench.metrics import streaming as _streaming
from dtsbench.metrics.confusion import ConfusionMatrix, scored_classes

__all__ = ["ConfusionMatrix", "scored_classes", *_consistency.__all__, *_streaming.__all__]
globals().update({_sym: getattr(_mod, _sym) for _mod in (_consistency, _streaming) for _sym in _mod.__all__})
