"""The terminal tables fit 100 columns: 4 fusers on the paper's classes (the reference run) and
19 SemanticKITTI classes with several fusers, without wrapping a cell."""
from __future__ import annotations

import io
import json
from pathlib import Path

import pytest

from dtsbench.outputs.tables import TABLE_WIDTH, iou_table, temporal_table, totals_table

ROOT = Path(__file__).resolve().parents[1]


def _width(table) -> int:
    from rich.console import Console

    console = Console(width=400, file=io.StringIO())
    return console.measure(table).maximum


def _text(table) -> str:
    from rich.console import Console

    console = Console(width=TABLE_WIDTH, record=True, file=io.StringIO())
    console.print(table)
    return console.export_text()


def _records(classes, fusers, seqs=("00", "01")):
    recs, totals = [], []
    for s in list(seqs) + ["total"]:
        for k, f in enumerate(fusers):
            r = {"sequence": s, "segmenter": "oracle", "fuser": f, "diagnostic": True, "classes": "x",
                 "scored_classes": classes, "iou": {c: 0.5 + 0.01 * k for c in classes}, "miou": 0.5 + 0.01 * k,
                 "scans": 10, "scored_scans": 3, "timings_ms": {"end_to_end": 12.0},
                 "consistency": {"flip_rate": 0.02, "vc5": 0.9}}
            (totals if s == "total" else recs).append(r)
    return recs, totals


def test_reference_run_tables_fit_100_columns():
    d = json.loads((ROOT / "baselines" / "results" / "dblidarnet-sim-v2-only" / "results.json").read_text())
    for t in (iou_table(d["records"], d["totals"]), totals_table(d["totals"], d["class_names"]),
              temporal_table(d["records"], d["totals"])):
        assert _width(t) <= TABLE_WIDTH
    text = _text(iou_table(d["records"], d["totals"]))
    assert "57.3 (+6.2)" in text  # bayes's total pedestrian IoU and its gain over none (the earlier weights' run)


@pytest.mark.parametrize("n_fusers", [1, 3, 5])
def test_nineteen_classes_fit_with_up_to_five_fusers(n_fusers):
    classes = [f"class-{i:02d}" for i in range(19)]
    fusers = ["none", "bayes", "vote", "ema", "mine"][:n_fusers]
    recs, totals = _records(classes, fusers)
    for r in recs + totals:
        r["miou_official"] = 0.4
    for t in (iou_table(recs, totals), totals_table(totals, classes), temporal_table(recs, totals)):
        assert _width(t) <= TABLE_WIDTH
    text = _text(iou_table(recs, totals))
    assert "official mIoU" in text and "class-18" in text


def test_many_fusers_on_the_paper_classes_stay_narrow():
    recs, totals = _records(["car", "pedestrian", "cyclist"], [f"fuser{k}" for k in range(8)])
    assert _width(iou_table(recs, totals)) <= TABLE_WIDTH
    assert _width(temporal_table(recs, totals)) <= TABLE_WIDTH


def test_change_by_sequence_pairs_each_sequence_and_skips_the_unpaired():
    from dtsbench.outputs.tables import change_by_sequence

    recs = [{"sequence": "0001", "fuser": "none", "iou": {"car": 0.5, "cyclist": None}},
            {"sequence": "0001", "fuser": "bayes", "iou": {"car": 0.625, "cyclist": 0.2}},
            {"sequence": "0000", "fuser": "none", "iou": {"car": 0.9, "cyclist": 0.1}},
            {"sequence": "0002", "fuser": "none", "iou": {"car": 0.9, "cyclist": 0.1}}]   # no bayes row
    recs.append({"sequence": "0000", "fuser": "bayes", "iou": {"car": 0.8, "cyclist": 0.1}})
    lines = change_by_sequence(recs, ["car", "cyclist"], "none", "bayes")
    assert lines == ["| sequence | car | cyclist |", "|---|---|---|",
                     "| 0000 | 90.0 -> 80.0 (-10.0) | 10.0 -> 10.0 (+0.0) |",
                     "| 0001 | 50.0 -> 62.5 (+12.5) | - |"]
