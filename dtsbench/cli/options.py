"""The command-line options several commands share (typer ``Annotated`` aliases: ``weights: Weights = None``) and their parsers."""
from __future__ import annotations

import inspect
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from dtsbench.errors import DtsbenchError
from dtsbench.plugins import parse_value

Data = Annotated[Optional[Path], typer.Option(
    "--data", help="Data set folder (KITTI tracking, SemanticKITTI, SqueezeSeg .npy set or a folder of "
                   "scans) or a ROS bag (.mcap, .db3, .bag, a ROS 2 bag folder); the layout is detected.")]
Benchmark = Annotated[Optional[str], typer.Option(
    "--benchmark", help="An embedded simulated benchmark by name, instead of a data folder (with neither: "
                        "the default one, see dtsbench.sim.benchmark.DEFAULT_BENCHMARK).")]
Split = Annotated[str, typer.Option("--split", help="Split of the embedded benchmark: test, train, val (sim-v2: streets for choosing checkpoints) or test2 (sim-v2: a second test set on new streets).")]
Format = Annotated[Optional[str], typer.Option(
    "--format", help="Reader to use (kitti_tracking, semantic_kitti, squeezeseg, folder, rosbag) instead of "
                     "detecting the layout.")]
Classes = Annotated[Optional[str], typer.Option(
    "--classes", help="Class set to score on where the data offers several (objects, semantic-kitti-19); "
                      "default the segmenter's.")]
Segmenter = Annotated[str, typer.Option(
    "--segmenter", help="Segmenter plugin name (dblidarnet, projection, oracle, ...) or file.py:Class.")]
SegmenterOpts = Annotated[Optional[list[str]], typer.Option(
    "--segmenter-opt", help="Segmenter option key=value (YAML scalar); repeatable.")]
Weights = Annotated[Optional[Path], typer.Option("--weights", help="Segmenter checkpoint (its 'weights' option).")]
Fusers = Annotated[str, typer.Option(
    "--fuser", help="Fuser(s), comma-separated (none, bayes, vote, ema, file.py:Class); all run on the "
                    "same segmenter output.")]
FuserOpts = Annotated[Optional[list[str]], typer.Option(
    "--fuser-opt", help="Fuser option fuser:key=value (to that fuser) or key=value (to every fuser that "
                        "takes the key); repeatable.")]
Progress = Annotated[Optional[bool], typer.Option(
    "--progress/--no-progress", help="Progress bars on stderr (default: when stderr is a terminal).")]
Topic = Annotated[Optional[str], typer.Option(
    "--topic", help="ROS bags: the sensor_msgs/PointCloud2 topic to read (default: the bag's only one).")]
FixedFrame = Annotated[Optional[str], typer.Option(
    "--fixed-frame", help="ROS bags: the tf frame the poses are expressed in (default: the root of the "
                          "cloud frame's /tf tree; without /tf every pose is the identity).")]
Rerun = Annotated[Optional[Path], typer.Option(
    "--rerun", help="Also write a Rerun recording (.rrd) here, headless: the points by ground truth, "
                    "segmenter and each fuser, the label flips, the ego pose, per-scan IoU and flip rate; "
                    "open it with `rerun FILE` (optional dependency group viewer).")]

Workers = Annotated[str, typer.Option(
    "--workers", help="Sequences evaluated at once, each a Ray task on a single-threaded worker "
                      "(Ray: the optional dependency group scale of dtsbench). N: N workers, N cores (1: this "
                      "process on one thread, no Ray). auto (default): one per usable core when there are "
                      "several sequences and at least 100 scans, else this process on the free cores. "
                      "Results are the same whatever the count.")]
RayAddress = Annotated[Optional[str], typer.Option(
    "--ray-address", help="Join this Ray cluster (auto, or HOST:PORT of its head) instead of starting a "
                          "local one; the data and --out must be on a file system every node sees.")]


def bag_opts(topic: str | None, fixed_frame: str | None) -> dict[str, Any]:
    """``--topic`` / ``--fixed-frame`` as the reader options of ``open_dataset`` (those given)."""
    return {k: v for k, v in (("topic", topic), ("fixed_frame", fixed_frame)) if v is not None}


def parse_opts(items: list[str] | None, what: str) -> dict[str, Any]:
    """``["a=1", "b=x"]`` -> {"a": 1, "b": "x"}; ``what`` names the flag in the error."""
    opts: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise DtsbenchError(f"{what} {item!r}: write it as key=value")
        opts[key.strip()] = parse_value(value.strip())
    return opts


def parse_fusers(text: str) -> list[str]:
    """``"none, bayes"`` -> ["none", "bayes"]; at least one."""
    fusers = [f.strip() for f in text.split(",") if f.strip()]
    if not fusers:
        raise DtsbenchError("--fuser: give at least one fuser (none for no fusion)")
    return fusers


def _accepts(cls: type, key: str) -> bool:
    try:
        params = inspect.signature(cls).parameters
    except (TypeError, ValueError):
        return True
    return key in params or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


def parse_fuser_opts(items: list[str] | None, fusers: list[str]) -> dict[str, dict[str, Any]]:
    """``fuser:key=value`` goes to that fuser; a plain ``key=value`` to every fuser that takes it."""
    from dtsbench import plugins
    from dtsbench.agent import _short_name

    names = {_short_name(f): f for f in fusers}
    out: dict[str, dict[str, Any]] = {n: {} for n in names}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise DtsbenchError(f"--fuser-opt {item!r}: write it as [fuser:]key=value")
        target, colon, k = key.strip().rpartition(":")
        val = parse_value(value.strip())
        if colon:
            if target not in names:
                raise DtsbenchError(f"--fuser-opt {item!r}: no fuser {target!r} in this run ({', '.join(names)})")
            out[target][k] = val
            continue
        takers = [n for n, spec in names.items() if _accepts(plugins.load("fusers", spec), k)]
        if not takers:
            raise DtsbenchError(f"--fuser-opt {item!r}: no fuser of this run ({', '.join(names)}) takes {k!r}")
        for n in takers:
            out[n][k] = val
    return {n: o for n, o in out.items() if o}


def split_list(values: list[str] | None) -> list[str] | None:
    """Repeated and comma-separated values as one list (None when none were given)."""
    return [v.strip() for item in values for v in item.split(",") if v.strip()] if values else None
