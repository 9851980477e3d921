"""Resuming an evaluation: what must be unchanged to continue a results.json, and the lock on its folder."""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Iterable, Mapping

from dtsbench.agent import Agent
from dtsbench.errors import DataError, DtsbenchError
from dtsbench.evaluation.scorers import versions


def fingerprints(agent: Agent, options: Iterable[Any] = ()) -> dict[str, str]:
    """{what: content hash} a resume must find unchanged besides the settings: the dtsbench version, every
    plugin class's source file, the segmenter's ``path`` and every option value that names a file."""
    import inspect
    from dtsbench.runtime.atomic import sha256
    out = {"dtsbench version": versions().get("dtsbench", "?")}
    plugins = [("segmenter", agent.segmenter)] + [(f"fuser {n}", f) for n, f in agent.fusers.items()]
    for what, obj in plugins:
        try:
            src = inspect.getsourcefile(type(obj))
        except TypeError:  # a class defined in C or in no file
            src = None
        if src and os.path.isfile(src):
            out[f"{what} source {os.path.abspath(src)}"] = sha256(src)

    def walk(value: Any) -> Iterable[str]:
        if isinstance(value, Mapping):
            value = list(value.values())
        if isinstance(value, (list, tuple)):
            for v in value:
                yield from walk(v)
        elif isinstance(value, (str, os.PathLike)) and str(value) and os.path.isfile(value):
            yield os.path.abspath(value)

    files = list(walk([getattr(agent.segmenter, "path", None), *options]))
    for f in dict.fromkeys(files):
        out[f"file {f}"] = sha256(f)
    return out


def load_previous(out: Path, config: dict) -> dict | None:
    path = out / "results.json"
    if not os.path.lexists(path):
        return None
    if not path.is_file():
        raise DataError(path, "cannot resume from it: not a regular file; give a new --out")
    try:
        prev = json.loads(path.read_text())
    except UnicodeDecodeError:
        raise DataError(path, "cannot resume from it: not a text file") from None
    except (OSError, ValueError) as exc:
        raise DataError(path, f"cannot resume from it: {exc}") from exc
    if not isinstance(prev, dict) or not isinstance(prev.get("config"), dict) \
            or not isinstance(prev.get("records", []), list):
        raise DataError(path, "cannot resume from it: not a dtsbench results file (expected a JSON object with "
                              "config and records); give a new --out or delete it")
    old = prev["config"]
    if old != config:
        diff = sorted(k for k in set(config) | set(old) if config.get(k) != old.get(k))
        if diff == ["fingerprints"]:
            was, now = old.get("fingerprints") or {}, config["fingerprints"]
            changed = [k for k in now if k in was and was[k] != now[k]]
            if changed:
                raise DtsbenchError(
                    f"{path}: {changed[0]} changed since these results were computed (content hash or version "
                    "differs): resuming would mix results of the old and the new; give a new --out or delete it")
        raise DtsbenchError(f"{path}: holds an evaluation with other settings ({', '.join(diff)} differ); "
                            "give a new --out or delete it")
    return prev


def holding_out(fn):
    """Run ``fn`` holding its ``out`` folder (``dtsbench.runtime.atomic.folder_lock``): a second run
    into the same folder is refused in one line while this one writes there."""
    import functools
    import inspect
    sig = inspect.signature(fn)

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        out = sig.bind(*args, **kwargs).arguments.get("out")
        if out is None:
            return fn(*args, **kwargs)
        from dtsbench.runtime.atomic import folder_lock
        with folder_lock(out):
            return fn(*args, **kwargs)

    return wrapper


def previous_stage_ms(out: Path) -> dict[str, float] | None:
    """The stage times a streaming evaluation in ``out`` (its results.json) ran with, if any."""
    try:
        scorers = json.loads((Path(out) / "results.json").read_text()).get("config", {}).get("scorers", [])
    except (OSError, ValueError, AttributeError):  # AttributeError: not a JSON object (the resume says so)
        return None
    for entry in scorers:
        if isinstance(entry, dict) and isinstance(entry.get("streaming"), dict):
            return entry["streaming"].get("stage_ms")
    return None
