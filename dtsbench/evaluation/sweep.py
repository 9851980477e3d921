"""``dtsbench sweep``: a fuser's options over a grid, every setting on the same segmenter outputs.

The segmenter runs once into ``OUT/outputs`` (its records are the ``none`` baseline); every setting
is one Ray Tune trial, an ``evaluate`` of the fuser on those outputs into ``OUT/trials/NAME``.
"""
from __future__ import annotations

import itertools
import json
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

from dtsbench.errors import DtsbenchError


def parse_grid(items: Sequence[str]) -> dict[str, list[Any]]:
    """``["clamp=3,5,10", "gate=0.25,0.5"]`` -> {"clamp": [3, 5, 10], "gate": [0.25, 0.5]}."""
    from dtsbench.plugins import parse_value
    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        vals = [parse_value(v.strip()) for v in values.split(",") if v.strip()]
        if not sep or not key.strip() or not vals:
            raise DtsbenchError(f"--grid {item!r}: write it as option=value1,value2,...")
        twice = sorted({str(v) for v in vals if [repr(x) for x in vals].count(repr(v)) > 1})
        if twice:
            raise DtsbenchError(f"--grid {item!r}: {', '.join(twice)} given twice; give each value once")
        if key.strip() in grid:
            raise DtsbenchError(f"--grid: {key.strip()!r} given twice; give all its values in one --grid")
        grid[key.strip()] = vals
    if not grid:
        raise DtsbenchError("--grid: give at least one option=value1,value2,...")
    return grid


def settings(grid: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    return [dict(zip(grid, combo)) for combo in itertools.product(*grid.values())]


def setting_name(fuser: str, setting: Mapping[str, Any]) -> str:
    return fuser + "".join(f" {k}={v}" for k, v in setting.items())


def _folder(name: str) -> str:
    return "".join(c if c.isalnum() or c in "=.-_" else "_" for c in name)


def _trial(config: dict) -> None:
    """One Ray Tune trial: the fuser with one setting on the recorded outputs."""
    from ray import tune
    from dtsbench.evaluation.evaluate import evaluate
    from dtsbench.runtime.threads import one_thread_process
    one_thread_process()
    job, setting = config["job"], config["setting"]
    name = setting_name(job["fuser"], setting)
    out = Path(job["out"]) / "trials" / _folder(name)
    results = evaluate(job["data"], segmenter="predictions", segmenter_opts={"path": job["outputs"]},
                       fusers={name: _make_fuser(job["fuser"], {**job["fuser_opts"], **setting})},
                       classes=job["classes"], out=out, max_frames=job["max_frames"], progress=False,
                       figure=False, sequences=job["sequences"], command=f"dtsbench sweep: {name}")
    miou = results.totals[0]["miou"]
    tune.report({"miou": miou if miou is not None else float("nan")})


def _make_fuser(spec: str, opts: Mapping[str, Any]):
    from dtsbench import plugins
    from dtsbench.agent import _construct
    return _construct(plugins.load("fusers", spec), "fuser", spec, dict(opts))


def sweep(*, fuser: str, grid: Mapping[str, Sequence[Any]], out: "str | os.PathLike[str]",
          data: Any = None, benchmark: str | None = None, split: str = "test", segmenter: str = "dblidarnet",
          segmenter_opts: Mapping[str, Any] | None = None, weights=None, fuser_opts: Mapping[str, Any] | None = None,
          classes: str | None = None, format: str | None = None, sequences=None, max_frames: int | None = None,
          workers: int | None = None, ray_address: str | None = None, progress: bool = False,
          log=print) -> dict[str, Any]:
    """Run every setting of ``grid`` for ``fuser`` on one recording of the segmenter's outputs."""
    from dtsbench.evaluation.evaluate import evaluate
    from dtsbench.evaluation.loop import resolve_data
    out = Path(out)
    combos = settings(grid)
    _make_fuser(fuser, {**(fuser_opts or {}), **combos[0]})  # a bad option fails here, in one line
    outputs = out / "outputs"
    source = resolve_data(data, benchmark, split, progress=progress)
    log(f"dtsbench sweep: the segmenter's outputs ({segmenter}) -> {outputs}")
    base = evaluate(source, segmenter=segmenter, segmenter_opts=segmenter_opts, weights=weights, fusers="none",
                    classes=classes, format=format, sequences=sequences, max_frames=max_frames,
                    out=out / "baseline", progress=progress, figure=False, save_probabilities=outputs,
                    command="dtsbench sweep: baseline")
    base_total = base.totals[0]
    job = {"fuser": fuser, "fuser_opts": dict(fuser_opts or {}), "out": os.fspath(out.resolve()),
           "outputs": os.fspath(outputs.resolve()), "data": os.fspath(Path(source).resolve()),
           "classes": base_total["classes"], "max_frames": max_frames,
           "sequences": [r["sequence"] for r in base.records]}
    todo = [s for s in combos if not _finished(out, fuser, s, job)]
    log(f"dtsbench sweep: {len(combos)} settings of {fuser}, {len(combos) - len(todo)} finished before; "
        f"running {len(todo)} as Ray Tune trials")
    if todo:
        _run_trials(job, todo, out, workers, ray_address, log)
    rows = [{"setting": s, "name": setting_name(fuser, s), "total": json.loads(
        (out / "trials" / _folder(setting_name(fuser, s)) / "results.json").read_text())["totals"][0]} for s in combos]
    table = {"fuser": fuser, "grid": {k: list(v) for k, v in grid.items()}, "baseline": base_total, "rows": rows,
             "segmenter": base_total["segmenter"]}
    write_outputs(out, table)
    return table


def _finished(out: Path, fuser: str, s: Mapping[str, Any], job: dict) -> bool:
    """Whether the trial of setting ``s`` finished before, with the plugin sources and files it
    would have now (a finished trial of an edited fuser is refused, not mixed with new ones)."""
    from dtsbench.agent import Agent
    from dtsbench.evaluation.resume import fingerprints
    from dtsbench.segmenters.predictions import PredictionsSegmenter
    name = setting_name(fuser, s)
    p = out / "trials" / _folder(name) / "results.json"
    try:
        old = json.loads(p.read_text())
    except (OSError, ValueError):
        return False
    if not old.get("complete"):
        return False
    opts = {**job["fuser_opts"], **s}
    agent = Agent(PredictionsSegmenter(job["outputs"]), {name: _make_fuser(fuser, opts)})
    now = fingerprints(agent, [{"path": job["outputs"]}, {name: opts}])
    was = (old.get("config") or {}).get("fingerprints") or {}
    changed = [k for k in now if k in was and was[k] != now[k]] + [k for k in now if k not in was]
    if changed:
        raise DtsbenchError(f"{p}: {changed[0]} changed since this trial ran: its rows would stand beside rows "
                            "of the changed code; give a new --out or delete the sweep folder")
    return True


def _last_line(error: BaseException) -> str:
    """What a failed trial's error says, in one line: its cause's message, else the last line of
    its (remote) traceback."""
    cause = getattr(error, "cause", None) or getattr(getattr(error, "__cause__", None), "cause", None)
    if isinstance(cause, BaseException) and str(cause):
        return " ".join(str(cause).split())
    lines = [ln.strip() for ln in str(error).splitlines() if ln.strip()]
    return lines[-1][:300] if lines else type(error).__name__


def _run_trials(job: dict, todo: list[dict], out: Path, workers: int | None, address: str | None,
                log=print) -> None:
    try:
        from ray import tune
    except ImportError:
        raise DtsbenchError("dtsbench sweep runs its trials on Ray Tune: pip install 'dtsbench[tune]'") from None
    import logging
    from dtsbench.evaluation.cluster import RaySession, cluster_cpus
    with RaySession(num_cpus=workers, address=address) as ray:
        limit = workers or cluster_cpus(ray)
        tuner = tune.Tuner(tune.with_resources(_trial, {"cpu": 1}),
                           param_space={"job": job, "setting": tune.grid_search(todo)},
                           tune_config=tune.TuneConfig(max_concurrent_trials=limit),
                           run_config=tune.RunConfig(name="tune", storage_path=os.fspath((out / "ray").resolve()),
                                                     verbose=0, failure_config=tune.FailureConfig(max_failures=1)))
        # Tune's own logging down to critical while the trials run: a failed trial is one line of ours
        levels = {lg: lg.level for lg in map(logging.getLogger, ("ray", "ray.tune", "ray.train", "ray.air"))}
        for lg in levels:
            lg.setLevel(logging.CRITICAL)
        try:
            results = tuner.fit()
        finally:
            for lg, level in levels.items():
                lg.setLevel(level)
        errors = [r for r in results if r.error is not None]
        for r in errors:
            log(f"dtsbench: sweep: the trial of {(r.config or {}).get('setting')} failed: {_last_line(r.error)}")
        if errors:
            raise DtsbenchError(f"{len(errors)} of {len(todo)} sweep settings failed (each named above); "
                                "finished settings are kept")


def write_outputs(out: Path, table: dict) -> None:
    """sweep.csv, sweep.md and sweep.png (``dtsbench.outputs.plots.figure_sweep``) from the table."""
    from dtsbench.runtime.atomic import atomic_write_text
    base, keys = table["baseline"], list(table["grid"])
    names = list(base["iou"])

    def pct(v):
        return "" if v is None else f"{100 * v:.2f}"

    lines = [",".join([*keys, "miou", "gain_vs_none", *names])]
    md = [f"# dtsbench sweep: {table['fuser']} on {table['segmenter']}'s outputs", "",
          "| " + " | ".join([*keys, "mIoU %", "gain vs none", *names]) + " |",
          "|" + "---|" * (len(keys) + 2 + len(names))]
    md.append("| " + " | ".join(["none"] + [""] * (len(keys) - 1) + [pct(base["miou"]), ""]
                                + [pct(base["iou"][n]) for n in names]) + " |")
    for r in table["rows"]:
        t = r["total"]
        gain = None if t["miou"] is None or base["miou"] is None else t["miou"] - base["miou"]
        vals, ious = [str(r["setting"][k]) for k in keys], [pct(t["iou"][n]) for n in names]
        lines.append(",".join([*vals, pct(t["miou"]), pct(gain), *ious]))
        md.append("| " + " | ".join([*vals, pct(t["miou"]), "" if gain is None else f"{100 * gain:+.2f}", *ious])
                  + " |")
    atomic_write_text(out / "sweep.csv", "\n".join(lines) + "\n")
    atomic_write_text(out / "sweep.md", "\n".join(md) + "\n")
    from dtsbench.outputs.charts import figure_sweep
    figure_sweep(table, out / "sweep.png")
