"""The command-line options several commands share (typer ``Annotated`` aliases: ``weights: Weights = None``),
grouped into the help panels ``DATA``, ``AGENT``, ``OUTPUT``, ``RUN``, and their parsers."""
from __future__ import annotations

import inspect
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from dtsbench.errors import DtsbenchError
from dtsbench.plugins import parse_value

DATA, AGENT, OUTPUT, STREAM, RUN = "Data", "Segmenter and fusers", "Output", "Streaming and consistency", "Run"


def opt(*names: Any, panel: str, help: str, **kw: Any) -> Any:
    """A typer option in a help panel (``--help`` groups the options by panel)."""
    return typer.Option(*names, help=help, rich_help_panel=panel, **kw)


Data = Annotated[Optional[Path], opt(
    "--data", panel=DATA, metavar="PATH", help="Data folder (KITTI tracking, SemanticKITTI, SqueezeSeg, "
    "scans) or ROS bag; the layout is detected.")]
Benchmark = Annotated[Optional[str], opt(
    "--benchmark", panel=DATA, metavar="NAME", help="Embedded simulated benchmark (sim-v2, sim-v4, ...) "
    "instead of --data; with neither, the default one.")]
Split = Annotated[str, opt("--split", panel=DATA, metavar="NAME", help="Benchmark split: test, train, val or test2.")]
Format = Annotated[Optional[str], opt(
    "--format", panel=DATA, metavar="READER", help="Reader (kitti_tracking, semantic_kitti, squeezeseg, folder, "
    "rosbag) instead of detecting it.")]
Classes = Annotated[Optional[str], opt(
    "--classes", panel=DATA, metavar="SET", help="Class set where the data has several (objects, "
    "semantic-kitti-19); default the segmenter's.")]
Sequences = Annotated[Optional[list[str]], opt("--sequence", "-s", panel=DATA, metavar="IDS", help="Sequences "
                                                 "(repeat or comma-separate; default all).")]
MaxFrames = Annotated[Optional[int], opt("--max-frames", panel=DATA, min=1, metavar="N", help="At most N scans a sequence.")]
Topic = Annotated[Optional[str], opt("--topic", panel=DATA, metavar="TOPIC", help="ROS bags: the PointCloud2 topic.")]
FixedFrame = Annotated[Optional[str], opt(
    "--fixed-frame", panel=DATA, metavar="FRAME", help="ROS bags: the tf frame of the poses (default the "
    "root of the /tf tree).")]
Segmenter = Annotated[str, opt("--segmenter", panel=AGENT, metavar="NAME",
                                help="dblidarnet, projection, oracle, predictions, a plugin or file.py:Class.")]
SegmenterOpts = Annotated[Optional[list[str]], opt(
    "--segmenter-opt", panel=AGENT, metavar="KEY=VAL", help="Segmenter option (YAML scalar); repeatable.")]
Weights = Annotated[Optional[Path], opt("--weights", panel=AGENT, metavar="PATH", help="Segmenter checkpoint.")]
Fusers = Annotated[str, opt(
    "--fuser", panel=AGENT, metavar="NAMES", help="Comma-separated: none, bayes, vote, ema, a plugin or "
    "file.py:Class; all get the same segmenter output.")]
FuserOpts = Annotated[Optional[list[str]], opt(
    "--fuser-opt", panel=AGENT, metavar="[F:]KEY=VAL", help="Fuser option, to fuser F or to every fuser that "
    "takes KEY; repeatable.")]
Progress = Annotated[Optional[bool], opt("--progress/--no-progress", panel=OUTPUT, help="Progress bars on stderr "
                                          "(default: on a terminal).")]
Rerun = Annotated[Optional[Path], opt(
    "--rerun", panel=OUTPUT, metavar="FILE", help="Also write a Rerun recording (.rrd): points by ground "
    "truth, segmenter and fuser, flips, pose; `rerun FILE` opens it (extra viewer).")]
Workers = Annotated[str, opt("--workers", panel=RUN, metavar="N|auto", help="Sequences at once, each a single-threaded "
    "Ray worker (extra scale); 1: this process, one thread; auto: one per core for 2+ sequences and 100+ scans.")]
RayAddress = Annotated[Optional[str], opt(
    "--ray-address", panel=RUN, metavar="ADDR", help="Join this Ray cluster (auto or HOST:PORT); data and "
    "--out on a file system every node sees.")]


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
