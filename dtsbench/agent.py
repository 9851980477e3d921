"""The agent: one segmenter feeding one or more fusers, checked and timed at every scan.

``Agent(segmenter, fusers)`` runs the segmenter ONCE per scan and hands the same probabilities to
every fuser. An exception in a plugin, or a bad output (shape, dtype, non-finite values, rows that
are not probabilities), becomes a one-line ``PluginError`` naming the plugin, the scan and the fault.
"""
from __future__ import annotations

import inspect
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from dtsbench import plugins
from dtsbench.errors import DtsbenchError, PluginError
from dtsbench.scan import Scan, read_only


@dataclass
class AgentStep:
    """What the agent produced for one scan."""

    probs: np.ndarray                                   # (N, C) segmenter output
    fused: dict[str, np.ndarray] = field(default_factory=dict)   # fuser -> (N, C) scores
    labels: dict[str, np.ndarray] = field(default_factory=dict)  # fuser -> (N,) int64 arg-max
    timings: dict[str, float] = field(default_factory=dict)      # "segment", "fuse:<name>" -> seconds


PROB_TOLERANCE = 1e-2
"""How far a segmenter's probability may stray below 0 or above 1, and a row's sum from 1 (float16
outputs round each entry to about 1e-3)."""


def plugin_label(obj: Any, kind: str, name: str | None = None) -> str:
    """How error messages name a plugin: ``fuser 'bayes' (dtsbench.fusers.bayes.BayesFuser)``."""
    cls = type(obj)
    where = f"{cls.__module__}.{cls.__qualname__}"
    if cls.__module__.startswith("dtsbench_user_plugin_"):  # a file.py:Class plugin: name its file
        where = f"{getattr(sys.modules.get(cls.__module__), '__file__', cls.__module__)}:{cls.__qualname__}"
    return f"{kind} {name or getattr(obj, 'name', cls.__name__)!r} ({where})"


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, SystemExit):
        return f"SystemExit({exc.code!r})"
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _check_methods(obj: Any, kind: str, name: str, methods: tuple[str, ...]) -> None:
    """Refuse a plugin that lacks one of the methods the agent calls (one line, before any scan)."""
    missing = [m for m in methods if not callable(getattr(obj, m.partition("(")[0], None))]
    if missing:
        raise PluginError(f"{plugin_label(obj, kind, name)} has no {' or '.join(missing)} method; "
                          f"a {kind} needs {' and '.join(methods)}")


def _fuser_name(f: Any) -> str:
    return str(getattr(f, "name", None) or type(f).__name__)


class Agent:
    """A segmenter and its fusers, driven scan by scan. ``fusers``: a mapping name -> fuser, or a list
    (named by their ``name``, else their class); the first one's labels are ``act``'s. ``segmenter``
    None: fusers only, fed elsewhere's probabilities through ``fuse`` (a replay)."""

    def __init__(self, segmenter: Any, fusers: Mapping[str, Any] | list[Any] | Any):
        self.segmenter = segmenter
        if isinstance(fusers, Mapping):
            items = [(str(k), v) for k, v in fusers.items()]
        else:
            items = [(_fuser_name(f), f) for f in (fusers if isinstance(fusers, (list, tuple)) else [fusers])]
        if not items:
            raise DtsbenchError("an agent needs at least one fuser (use 'none' for no fusion)")
        names = [n for n, _ in items]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise DtsbenchError(f"fuser names must be unique, got {', '.join(dup)} twice")
        self.fusers: dict[str, Any] = dict(items)
        self.seg_name = str(getattr(segmenter, "name", type(segmenter).__name__))
        self._scan_where = ""
        if segmenter is not None:
            _check_methods(segmenter, "segmenter", self.seg_name, ("reset()", "predict(scan)"))
        for name, f in self.fusers.items():
            _check_methods(f, "fuser", name, ("reset()", "update(scan, probs)"))

    @property
    def fuser_names(self) -> list[str]:
        return list(self.fusers)

    @property
    def needs_ground_truth(self) -> bool:
        return bool(getattr(self.segmenter, "needs_ground_truth", False))

    def _call(self, label: str, what: str, fn, *args, where: str | None = None):
        where = self._scan_where if where is None else where
        try:
            return fn(*args)
        except DtsbenchError as exc:
            if isinstance(exc, PluginError) and label in str(exc):
                raise
            raise PluginError(f"{label} failed in {what}{where}: {_one_line(exc)}") from exc
        except (Exception, SystemExit) as exc:  # SystemExit too: a plugin's sys.exit() is no success
            raise PluginError(f"{label} raised in {what}{where}: {_one_line(exc)}") from exc

    @staticmethod
    def _check(label: str, what: str, out: Any, n: int, c: int | None, where: str, probs: bool = False) -> np.ndarray:
        """``out`` if it is (n, c) finite float scores (and, with ``probs``, rows of probabilities)."""
        def fault(msg: str) -> PluginError:
            return PluginError(f"{label} returned a bad result from {what}{where}: {msg}")
        if not isinstance(out, np.ndarray):
            raise fault(f"expected a numpy array, got {type(out).__name__}")
        if out.ndim != 2 or out.shape[0] != n or (c is not None and out.shape[1] != c):
            raise fault(f"shape {tuple(out.shape)}, expected ({n}, {'C' if c is None else c})")
        if not np.issubdtype(out.dtype, np.floating):
            raise fault(f"dtype {out.dtype}, expected float32 scores")
        if out.size and not np.isfinite(out).all():
            raise fault(f"{int((~np.isfinite(out)).any(axis=1).sum())} of {n} points have NaN or infinite scores")
        if probs and out.size:  # in [0, 1], each row summing to 1
            lo, hi = float(out.min()), float(out.max())
            off = float(np.abs(out.sum(axis=1, dtype=np.float64) - 1.0).max())
            if lo < -PROB_TOLERANCE or hi > 1 + PROB_TOLERANCE or off > PROB_TOLERANCE:
                raise fault(f"not probabilities (values {lo:.3g}..{hi:.3g}, rows summing up to {off:.3g} away "
                            "from 1); return each point's class probabilities, rows summing to 1")
        return out

    def reset(self) -> None:
        """A new sequence starts: reset the segmenter and every fuser."""
        self._scan_where = ""
        if self.segmenter is not None:
            self._call(plugin_label(self.segmenter, "segmenter", self.seg_name), "reset()", self.segmenter.reset)
        for name, f in self.fusers.items():
            self._call(plugin_label(f, "fuser", name), "reset()", f.reset)

    def observe_ground_truth(self, labels: np.ndarray | None) -> None:
        """Hand this scan's ground truth to a segmenter that asks for it (the oracle); else no-op."""
        if self.needs_ground_truth:
            self._call(plugin_label(self.segmenter, "segmenter", self.seg_name), "observe_ground_truth()",
                       self.segmenter.observe_ground_truth, labels)

    def step(self, scan: Scan) -> AgentStep:
        """Segment once, fuse with every fuser, take each fuser's arg-max."""
        return self.fuse(scan, *self.segment(scan))

    def segment(self, scan: Scan, segmenter: Any = None) -> tuple[np.ndarray, float]:
        """The segmenter's checked (N, C) probabilities for ``scan`` and the seconds it took (``step``'s first
        half); ``segmenter``: a copy of the agent's to run instead (a thread's, ``dtsbench.evaluation.loop``)."""
        seg = self.segmenter if segmenter is None else segmenter
        where, classes = _where(scan), getattr(seg, "classes", None)
        label = plugin_label(seg, "segmenter", self.seg_name)
        t0 = time.perf_counter()
        probs = self._call(label, "predict()", seg.predict, scan, where=where)
        t1 = time.perf_counter()
        c = None if classes is None else len(classes)
        return self._check(label, "predict()", probs, len(scan), c, where, probs=True), t1 - t0

    def fuse(self, scan: Scan, probs: np.ndarray, segment_s: float = 0.0) -> AgentStep:
        """Every fuser on ``probs`` (``segment``'s output for ``scan``), each one's arg-max."""
        where = self._scan_where = _where(scan)
        n, c = len(scan), probs.shape[1]
        if len(self.fusers) > 1 and probs.flags.writeable:
            # Every fuser gets the same array: read-only, so that no fuser can change another's input.
            probs = read_only(probs)
        result = AgentStep(probs=probs, timings={"segment": segment_s})
        for name, f in self.fusers.items():
            label = plugin_label(f, "fuser", name)
            t0 = time.perf_counter()
            fused = self._call(label, "update()", f.update, scan, probs, where=where)
            fused = self._check(label, "update()", fused, n, c, where)
            labels = fused.argmax(axis=1) if n else np.zeros(0, dtype=np.int64)
            result.timings[f"fuse:{name}"] = time.perf_counter() - t0
            result.fused[name], result.labels[name] = fused, labels.astype(np.int64, copy=False)
        return result

    def act(self, scan: Scan) -> np.ndarray:
        """The first fuser's (N,) int64 labels for ``scan`` (the Gymnasium action)."""
        return self.step(scan).labels[next(iter(self.fusers))]


def _where(scan: Scan) -> str:
    """`` at scan SEQ/FRAME``: where a plugin's fault happened, for its one-line error."""
    return f" at scan {scan.sequence}/{scan.frame}" if scan.sequence else f" at frame {scan.frame}"


def build_agent(segmenter: str | Any = "dblidarnet", fusers: str | list[Any] | Mapping[str, Any] = ("none",),
                segmenter_opts: Mapping[str, Any] | None = None,
                fuser_opts: Mapping[str, Mapping[str, Any]] | None = None) -> Agent:
    """An Agent from plugin names (``dtsbench.plugins.load``) or ready objects. ``fusers``: "a,b", a list of
    names / objects, or a mapping name -> object; ``fuser_opts``: fuser name -> its keyword options."""
    seg = segmenter
    if isinstance(segmenter, str):
        seg = _construct(plugins.load("segmenters", segmenter), "segmenter", segmenter, dict(segmenter_opts or {}))
        if not getattr(seg, "name", None):
            seg.name = segmenter
    fuser_opts = dict(fuser_opts or {})
    if isinstance(fusers, str):
        fusers = [s.strip() for s in fusers.split(",") if s.strip()]
    if isinstance(fusers, Mapping):
        built: Any = dict(fusers)
    else:
        built = {}
        for f in fusers:
            if isinstance(f, str):
                cls = plugins.load("fusers", f)
                name = _short_name(f)
                if name in built:
                    raise DtsbenchError(f"fuser {name!r} given twice")
                built[name] = _construct(cls, "fuser", f, dict(fuser_opts.get(name, fuser_opts.get(f, {}))))
            else:
                built[_fuser_name(f)] = f
    given = set(built) | {f for f in ([] if isinstance(fusers, Mapping) else fusers) if isinstance(f, str)}
    unknown = set(fuser_opts) - given
    if unknown:
        raise DtsbenchError(f"options given for fuser(s) not in the run: {', '.join(sorted(unknown))}")
    return Agent(seg, built)


def _short_name(spec: str) -> str:
    """The name a fuser spec is reported under: ``bayes``, or ``MyFuser`` for ``file.py:MyFuser``."""
    path, _, cls = spec.rpartition(":")
    return cls if path.endswith(".py") else spec


def _construct(cls: type, kind: str, name: str, opts: dict[str, Any]) -> Any:
    try:
        inspect.signature(cls).bind(**opts)
    except TypeError as exc:  # options the class does not take (or lacks a required one)
        raise PluginError(f"{kind} {name!r}: bad options {opts}: {_one_line(exc)}") from exc
    except ValueError:  # no signature to check (a builtin): the call below tells
        pass
    try:
        return cls(**opts)
    except DtsbenchError:
        raise
    except Exception as exc:  # a fault inside the constructor: name the files it was given (a checkpoint)
        files = [f"{k}={v}" for k, v in opts.items()
                 if isinstance(v, (str, os.PathLike)) and str(v) and os.path.isfile(v)]
        given = f" from {', '.join(files)}" if files else ""
        raise PluginError(f"{kind} {name!r} could not be built{given}: {_one_line(exc)}") from exc
