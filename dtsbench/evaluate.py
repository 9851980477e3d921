"""``dtsbench.evaluate``: the public names of the evaluation, re-exported from ``dtsbench.evaluation``.

The code lives in one module per job (see ``dtsbench.evaluation``): the loop (``evaluate``,
``run_sequence``, the ``Scorer`` protocol and ``ScoredScan``: ``dtsbench.evaluation.loop``),
what to run (``open_agent``, ``resolve_data``: ``.resolve``), records and totals
(``make_record``, ``total_records``, ``versions``: ``.records``), resuming (``fingerprints``:
``.resume``), prediction files (``PredictionWriter``: ``.predictions``) and ``dtsbench bench``
(``bench``: ``.bench``). Import from here or from those modules: the objects are the same.
"""
from __future__ import annotations

from dtsbench.evaluation.bench import bench
from dtsbench.evaluation.loop import ScoredScan, Scorer, evaluate, run_sequence
from dtsbench.evaluation.predictions import PredictionWriter, prediction_writer
from dtsbench.evaluation.records import (
    OFFICIAL_MIOU_CLASS_SETS,
    RESULTS_VERSION,
    make_record,
    total_records,
    versions,
)
from dtsbench.evaluation.resolve import open_agent, open_for, resolve_data, with_weights
from dtsbench.evaluation.resume import file_hash, fingerprints

__all__ = [
    "OFFICIAL_MIOU_CLASS_SETS",
    "PredictionWriter",
    "RESULTS_VERSION",
    "ScoredScan",
    "Scorer",
    "bench",
    "evaluate",
    "file_hash",
    "fingerprints",
    "make_record",
    "open_agent",
    "open_for",
    "prediction_writer",
    "resolve_data",
    "run_sequence",
    "total_records",
    "versions",
    "with_weights",
]
