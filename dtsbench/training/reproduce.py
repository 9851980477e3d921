"""The paper's experiments as protocols run end to end: ``reproduce("table4" | "table2" | "table3", ...)``.

A protocol is data (``VIEWS``, ``RECIPE``, ``FUSERS``) and units of work: Table IV two folds of
KITTI tracking sequences, each trained on the other's test sequences; Tables II/III one preset per
row, trained on SqueezeSeg ``train.txt`` and tested on ``val.txt``. A unit trains into
``<out>/<unit>/model.pt`` and is evaluated into ``<out>/<unit>/eval``; ``<out>/results.json`` and
``results.csv`` are rewritten after each unit. A rerun with the same settings skips finished units
and resumes an unfinished one; other settings in the same ``out`` are refused.
"""
from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Callable, Sequence

import numpy as np

from dtsbench.errors import DataError, DtsbenchError
from dtsbench.training.config import TrainConfig, check

TABLES = ("table4", "table2", "table3")
RECIPE = {"lr": 1e-4, "l2": 5e-4, "batch_size": 2, "class_weights": "squeezeseg", "augment": False}
"""Section IV-B: Adam, learning rate 1e-4, weight decay 5e-4, batch 2, class weights larger for
pedestrian and cyclist (the authors' [1, 4, 10, 20]); no sensor augmentation (dtsbench's own)."""
VIEWS = {"table4": "kitti-tracking", "table2": "squeezeseg", "table3": "squeezeseg"}
"""Section V-B: 64 x 324 x 5 for KITTI tracking; Section IV: 64 x 512 x 5 for SqueezeSeg."""
FUSERS = {"table4": ("none", "bayes"), "table2": ("none",), "table3": ("none",)}
FUSER_OPTS = {"bayes": {"method": "kdtree"}}
"""The paper's association, the nearest previous point (Euclidean), by scipy's exact k-d tree:
the same matches as the default compiled search, with nothing to compile on a fresh machine."""
METHODS = {"none": "DBLiDARNet", "bayes": "Bayes filter"}
CLASSES = ("car", "pedestrian", "cyclist")
SIM_FRAMES = 25
"""Frames per simulated sequence in the SqueezeSeg layout when --max-frames is not given."""
SIMULATED = ("simulated data are not the paper's data: these numbers test the pipeline, "
             "not the paper (give --data for the real benchmark)")
KITTI_URL = "https://www.cvlibs.net/datasets/kitti/eval_tracking.php"


def paper_tables() -> dict:
    """baselines/paper/deeptemporalseg.yaml: the paper's Tables II, III and IV as data."""
    import yaml
    here = Path(__file__).resolve().parents[2] / "baselines" / "paper" / "deeptemporalseg.yaml"
    paths = [here, *(Path(p) / "share" / "dtsbench" / "paper" / here.name for p in (sys.prefix, sys.base_prefix))]
    path = next((p for p in paths if p.is_file()), here)
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise DataError(path, f"the paper's tables cannot be read ({exc.strerror or exc})") from None


def table4_folds(sequences: Sequence[str]) -> list[dict]:
    """Two folds over ``sequences`` (sorted, alternately): fold k tests on its share and trains on
    the other's. On KITTI tracking the sequences are the 20 of the paper's Table IV (0001 is in none)."""
    seqs = sorted(sequences)
    tests = [seqs[0::2], seqs[1::2]]
    for k, test in enumerate(tests):
        if not test:
            raise DtsbenchError(f"fold {k + 1} of Table IV has no sequence (only {', '.join(seqs) or 'none'} "
                                f"chosen): give --sequence ids of both folds, or none for all")
    return [{"train": tests[1 - k], "test": tests[k]} for k in range(2)]


def resolve_data(table: str, data: "Path | None", out: Path, max_frames: int | None) -> tuple[Path, bool]:
    """(the data root, whether simulated): ``data`` checked for what the table needs, or the
    embedded benchmark (sim-v2; for Tables II/III written in the SqueezeSeg layout into ``out``)."""
    from dtsbench.sim.benchmark import DEFAULT_BENCHMARK, benchmark_path
    if data is None:
        if table == "table4":
            return benchmark_path(DEFAULT_BENCHMARK, "train"), True
        from dtsbench.sim.squeezeseg_layout import write_lidar_2d
        parts = {"train": benchmark_path(DEFAULT_BENCHMARK, "train"), "val": benchmark_path(DEFAULT_BENCHMARK, "test")}
        return write_lidar_2d(out / "sim-squeezeseg", parts, max_frames or SIM_FRAMES), True
    data = Path(data)
    if not data.is_dir():
        raise DataError(data, "no such folder")
    if table == "table4":
        split = data / "training" if (data / "training").is_dir() else data
        if not (split / "velodyne").is_dir():
            raise DataError(split / "velodyne", "no velodyne scans (labels alone are not enough): download "
                            f"data_tracking_velodyne.zip (with label_2, calib, oxts) from {KITTI_URL}")
    else:
        from dtsbench.datasets.squeezeseg import image_set
        for split in ("train", "val"):
            image_set(data, split)
    return data, False


def units(table: str, root: Path, sequences: Sequence[str] | None, simulated: bool) -> list[dict]:
    """The units of work: name, preset, and where each trains and tests."""
    if table == "table4":
        from dtsbench.datasets.base import open_dataset
        have = open_dataset(root, format="kitti_tracking").sequences
        pool = have if simulated else [s for s in have if s in paper_tables()["table4"]["rows"]]
        if sequences:
            missing = [s for s in sequences if s not in have]
            if missing:
                raise DataError(root, f"--sequence {', '.join(missing)}: not in the data ({', '.join(have)})")
            pool = [s for s in pool if s in sequences]
        return [{"name": f"fold{k + 1}", "row": None, "preset": "dblidarnet", "train": {"sequences": f["train"]},
                 "test": {"sequences": f["test"]}} for k, f in enumerate(table4_folds(pool))]
    rows = {"DBLiDARNet": "dblidarnet"} if table == "table2" else paper_tables()["table3"]["presets"]
    return [{"name": preset, "row": row, "preset": preset, "train": {"split": "train"}, "test": {"split": "val"}}
            for row, preset in rows.items()]


def _opened(root: Path, table: str, where: dict):
    """The data set of a unit's ``train`` or ``test`` side, restricted to its sequences."""
    from dtsbench.datasets.base import open_dataset
    fmt = "kitti_tracking" if table == "table4" else "squeezeseg"
    ds = open_dataset(root, format=fmt, options={"split": where.get("split")})
    seqs = where.get("sequences", ds.sequences)
    return SimpleNamespace(root=ds.root, sequences=list(seqs), sequence=ds.sequence, classes=ds.classes)


def train_unit(root: Path, table: str, unit: dict, cfg: TrainConfig, ckpt: Path, log, progress: bool) -> dict:
    """Train one unit through ``trainer.train``, resuming ``ckpt`` where it exists; its meta."""
    from dtsbench.projection import get_view
    from dtsbench.training.data import load_dataset_examples
    from dtsbench.training.trainer import train
    if ckpt.is_file():   # a run that finished (its last save records why it stopped) is not touched again
        from dtsbench.segmenters.dblidarnet.checkpoint import load
        meta = load(ckpt).get("meta", {})
        if "stop_reason" in meta and meta.get("train_config", {}).get("steps") == cfg.steps:
            log(f"{unit['name']}: {ckpt} finished training ({meta['stop_reason']}), kept")
            return meta
    ds = _opened(root, table, unit["train"])
    tr, va, rec = load_dataset_examples(ds, get_view(cfg.view), cfg, progress=progress)
    log(f"{unit['name']}: {rec['train_frames']} training frames, {rec['val_frames']} validation frames")
    return train(tr, va, ds.classes, cfg, ckpt, resume=ckpt if ckpt.is_file() else None,
                 data_record={"path": str(root), **rec, **unit["train"]}, progress=progress, log=log)


def _now() -> str:
    from datetime import datetime, timezone
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _row(name: str, method: str, ours: dict | None, paper: Sequence | None) -> dict:
    """One line of the comparison: IoU % per class (and their mean), ours, the paper's, the difference."""
    o = {c: None if (v := (ours or {}).get(c)) is None else round(100.0 * float(v), 1) for c in CLASSES}
    p = {c: (None if paper is None or paper[i] == "-" else float(paper[i])) for i, c in enumerate(CLASSES)}
    for d in (o, p):
        vals = [v for v in d.values() if v is not None]
        d["mean"] = round(float(np.mean(vals)), 1) if vals else None
    diff = {c: None if o[c] is None or p[c] is None else round(o[c] - p[c], 1) for c in o}
    if [o[c] is None for c in CLASSES] != [p[c] is None for c in CLASSES]:
        diff["mean"] = None   # means over different classes are not compared
    return {"row": name, "method": method, "ours": o, "paper": p, "diff": diff}


def comparison(table: str, done: list[dict], paper: dict) -> list[dict]:
    """Our rows beside the paper's: Table IV per sequence and method, with the mean over sequences
    and our pooled total; Tables II/III one row per preset (the totals of its evaluation)."""
    from dtsbench.evaluation.scorers import total_records
    from dtsbench.labels import OBJECTS
    if table != "table4":
        ours = {u["row"]: u for u in done}
        return [_row(row, ours[row]["preset"] if row in ours else "-", ours[row]["totals"]["none"] if row in ours
                     else None, vals) for row, vals in paper["rows"].items()]
    recs = [r for u in done for r in u["records"]]
    by = {(r["sequence"], r["fuser"]): r["iou"] for r in recs}
    rows = []
    for seq in sorted({*paper["rows"], *(s for s, _ in by)}):
        vals = paper["rows"].get(seq)
        for k, f in enumerate(FUSERS["table4"]):
            rows.append(_row(seq, METHODS[f], by.get((seq, f)), None if vals is None else vals[3 * k:3 * k + 3]))
    for f in FUSERS["table4"]:
        mine = [r for r in rows if r["method"] == METHODS[f]]
        mean = _row("mean", METHODS[f], None, None)
        for c in mean["ours"]:
            for side in ("ours", "paper"):
                v = [r[side][c] for r in mine if r[side][c] is not None]
                mean[side][c] = round(float(np.mean(v)), 1) if v else None
            mean["diff"][c] = None if None in (mean["ours"][c], mean["paper"][c]) else round(
                mean["ours"][c] - mean["paper"][c], 1)
        rows.append(mean)
    if recs:
        for t in total_records(recs, {}, OBJECTS):
            rows.append(_row("total (pooled)", METHODS[t["fuser"]], t["iou"], None))
    return rows


def render(result: dict) -> str:
    """The comparison as a text table: per class, ours / the paper's / the difference."""
    def cell(r, c):
        o, p, d = (r[k][c] for k in ("ours", "paper", "diff"))
        return " ".join("-".rjust(w) if v is None else f"{v:{'+' if k == 2 else ''}{w}.1f}"
                        for k, (v, w) in enumerate(((o, 5), (p, 5), (d, 6))))
    cols = [*CLASSES, "mean"]
    lines = [result["caption"], *([f"NOTE: {SIMULATED}"] if result["data"]["simulated"] else []),
             f"{'row':28} {'method':13} " + " | ".join(f"{c + ' ours paper diff':>18}" for c in cols)]
    lines += [f"{r['row'][:28]:28} {r['method'][:13]:13} " + " | ".join(f"{cell(r, c):>18}" for c in cols)
              for r in result["rows"]]
    return "\n".join(lines)


def _write(out: Path, result: dict) -> None:
    from dtsbench.runtime.atomic import atomic_write_text
    atomic_write_text(out / "results.json", json.dumps(result, indent=1) + "\n")
    lines = ["row,method,class,ours,paper,diff"] + [
        ",".join(map(str, (f'"{r["row"]}"', r["method"], c, *("" if r[k][c] is None else r[k][c]
                                                              for k in ("ours", "paper", "diff")))))
        for r in result["rows"] for c in [*CLASSES, "mean"]]
    atomic_write_text(out / "results.csv", "\n".join(lines) + "\n")


def reproduce(table: str, out: "str | os.PathLike[str]", *, data: "Path | None" = None, steps: int | None = None,
              max_frames: int | None = None, device: str | None = None, sequences: Sequence[str] | None = None,
              progress: bool = False, log: Callable[[str], None] = print, command: str = "") -> dict:
    """Run (or go on with) one table's protocol into ``out``; returns the results.json content."""
    from dtsbench.evaluation.evaluate import evaluate
    from dtsbench.evaluation.scorers import versions
    from dtsbench.runtime.machine import machine
    from dtsbench.runtime.atomic import sha256
    if table not in TABLES:
        raise DtsbenchError(f"no table {table!r}; tables: {', '.join(TABLES)}")
    import torch
    if device and device.startswith("cuda") and not torch.cuda.is_available():
        built = "built without CUDA" if torch.version.cuda is None else "no CUDA device visible"
        raise DtsbenchError(f"--device {device}: CUDA is not available here (torch {torch.__version__}, {built}); "
                            "use --device cpu, or install a CUDA build of torch on a machine with a GPU")
    out = Path(out)
    root, simulated = resolve_data(table, data, out, max_frames)
    if simulated:
        log(f"dtsbench: {SIMULATED}")
    todo = units(table, root, sequences, simulated)
    base = check(TrainConfig(view=VIEWS[table], steps=steps, device=device, max_val_frames=max_frames or 64, **RECIPE))
    paper = paper_tables()[table]
    settings = {"table": table, "data": str(root), "simulated": simulated, "steps": steps, "max_frames": max_frames,
                "recipe": {**RECIPE, "view": base.view, "epochs": base.epochs, "fuser_opts": FUSER_OPTS}, "units": todo}
    prev_path = out / "results.json"
    prev = json.loads(prev_path.read_text()) if prev_path.is_file() else None
    if prev is not None and prev.get("settings") != json.loads(json.dumps(settings)):
        raise DtsbenchError(f"{prev_path}: holds a run with other settings (table, data, --steps, --max-frames "
                            "or --sequence); give another --out to start a new one")
    finished = {u["name"]: u for u in (prev or {}).get("done", [])}
    main = os.environ.get("RANK", "0") == "0"   # under torchrun every rank trains, rank 0 evaluates
    result = {"table": table, "caption": paper["caption"], "command": command, "settings": settings,
              "data": {"root": str(root), "simulated": simulated}, "view": base.view, "recipe": settings["recipe"],
              "folds": [{"train": u["train"]["sequences"], "test": u["test"]["sequences"]} for u in todo]
              if table == "table4" else None,
              "versions": versions(), "machine": machine(), "started": (prev or {}).get("started", _now()), "finished": None,
              "done": [], "rows": [], "complete": False}
    for unit in todo:
        if unit["name"] in finished:
            log(f"{unit['name']}: finished in an earlier run, skipped")
            result["done"].append(finished[unit["name"]])
            continue
        udir, t0 = out / unit["name"], time.monotonic()
        ckpt = udir / "model.pt"
        cfg = replace(base, preset=unit["preset"], max_frames=max_frames * len(
            unit["train"].get("sequences") or _opened(root, table, unit["train"]).sequences) if max_frames else None)
        meta = train_unit(root, table, unit, cfg, ckpt, log, progress)
        if not main:
            continue
        res = evaluate(data=root, format="kitti_tracking" if table == "table4" else "squeezeseg",
                       data_opts={"split": unit["test"].get("split")}, sequences=unit["test"].get("sequences"),
                       fusers=FUSERS[table], fuser_opts=FUSER_OPTS if table == "table4" else None, weights=ckpt, segmenter_opts={"device": device} if device else None,
                       max_frames=max_frames, out=udir / "eval", progress=progress, figure=False, log=log,
                       command=command)
        result["done"].append({
            "name": unit["name"], "row": unit["row"], "preset": unit["preset"], "train": unit["train"],
            "test": unit["test"], "checkpoint": str(ckpt), "sha256": sha256(ckpt), "step": meta["step"],
            "train_minutes": meta.get("minutes"), "train_config": asdict(cfg),
            "seconds_per_step": None if not meta["step"] else round(60 * (meta.get("minutes") or 0) / max(
                meta["step"] - (meta["runs"][-1]["start_step"] if meta.get("runs") else 0), 1), 3),
            "eval": str(udir / "eval" / "results.json"), "wall_s": round(time.monotonic() - t0, 1),
            "records": [{k: r[k] for k in ("sequence", "segmenter", "fuser", "diagnostic", "iou", "confusion", "scans", "scored_scans")} for r in res.records],
            "totals": {t["fuser"]: t["iou"] for t in res.totals}})
        result["rows"] = comparison(table, result["done"], paper)
        _write(out, result)
    result.update(rows=comparison(table, result["done"], paper), complete=len(result["done"]) == len(todo),
                  finished=_now())
    if main:
        _write(out, result)
    return result
