"""What a training run uses (``TrainConfig``), read from YAML data and ``KEY=VALUE`` settings, and checked.

``from_values`` applies defaults, ``--config FILE.yaml``, ``--set KEY=VALUE`` and options in that order;
``check`` refuses a value out of range in one line naming the field as the user gave it.
"""
from __future__ import annotations

import math
import os
import typing
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping

from dtsbench.errors import DtsbenchError

NAMED_CLASS_WEIGHTS = ("inverse-sqrt", "median-freq", "squeezeseg", "none")
PATH_FIELDS = ("distill",)
"""Fields that name a file: in a config file, relative to the file's folder."""


@dataclass
class TrainConfig:
    """Everything a training run uses; stored in the checkpoint's meta."""

    view: str = "kitti-tracking"        # squeezeseg (64x512), kitti-tracking (64x324), full (64x2048)
    preset: str = "dblidarnet"          # architecture, or a Table III ablation (dblidarnet.net.PRESETS)
    epochs: int = 10
    steps: int | None = None            # stop after this many optimiser steps in total
    max_minutes: float | None = None    # stop (after a checkpoint) after this much wall time
    batch_size: int = 2
    lr: float = 1e-4                    # Adam
    l2: float = 5e-4                    # factor of sum(w^2)/2 over the convolution weights
    class_weights: str = "inverse-sqrt"  # inverse-sqrt | median-freq | squeezeseg | none | "1,4,10,20"
    crop_width: int | None = None       # random horizontal crops this wide (None: whole images)
    object_crop_prob: float = 0.5       # chance a crop is centred on an object pixel
    flip: bool = True                   # random left-right mirroring
    dropout: float = 0.2                # after each dense layer
    max_frames: int | None = None       # at most this many training frames, evenly spaced
    val_fraction: float = 0.1           # tail of each sequence held out for validation
    max_val_frames: int | None = 64
    seed: int = 0
    checkpoint_every: int = 200         # steps
    val_every: int | None = None        # steps between extra validations (besides each epoch end)
    lr_drop_at: float | None = None     # fraction of the run (steps, or max_minutes) after which
    lr_drop_factor: float = 0.1         # the learning rate is multiplied by lr_drop_factor
    threads: int | None = None          # torch CPU threads
    device: str | None = None           # cpu, cuda, cuda:N (None: cuda if present)
    augment: bool = True                # sensor augmentation of every training image (data.augment)
    real_share: float = 0.3             # share of batch items drawn from pseudo-labelled scans
    yaw_views: int = 8                  # projections per pseudo-labelled scan, 360/yaw_views apart
    real_masks: float = 0.0             # chance a simulated image takes a real scan's empty pixels
    weight_ema: float = 0.0             # decay of a moving average of the weights, validated and kept; 0: off
    teacher: str | None = None          # pseudo-label teacher "segmenter+fuser" (projection+bayes by default)
    distill: str | None = None          # DBLiDARNet checkpoint whose outputs on simulated items anchor
    distill_weight: float = 1.0         # the student (KL term of that weight; Learning without Forgetting)


FIELDS = tuple(f.name for f in fields(TrainConfig))
_HINTS = typing.get_type_hints(TrainConfig)


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


_KIND_WORDS = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def coerce(name: str, value: Any, where: str) -> Any:
    """``value`` as field ``name`` holds it, or a one-line DtsbenchError naming ``where``."""
    if name not in FIELDS:
        raise DtsbenchError(f"{where}: unknown key {name!r}; known: {', '.join(FIELDS)}")
    args = typing.get_args(_HINTS[name])   # (base, NoneType) where None is allowed
    optional = type(None) in args
    base = next(a for a in args if a is not type(None)) if optional else _HINTS[name]
    if value is None and optional:
        return None
    if (base is bool and isinstance(value, bool) or base is str and isinstance(value, str)
            or base is int and _number(value) and isinstance(value, int)):
        return value
    if base is float and (_number(value) or isinstance(value, str)):
        try:
            return float(value)   # YAML reads 1e-5 (no dot) as a string
        except ValueError:
            pass
    if name == "class_weights" and isinstance(value, list) and value and all(map(_number, value)):
        return ",".join(repr(float(v)) for v in value)
    want = _KIND_WORDS[base] + (" or null" if optional else "")
    raise DtsbenchError(f"{where}: {name} must be {want}, got {value!r}")


def read_config_file(path: "str | os.PathLike[str]") -> dict[str, Any]:
    """The mapping of a ``--config`` YAML file (field name -> value), unchecked but for the
    relative paths of ``PATH_FIELDS``, which are made relative to the file's folder."""
    import yaml
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DtsbenchError(f"{path}: no such config file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DtsbenchError(f"{path}: cannot read the config file ({getattr(exc, 'strerror', None) or exc})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        raise DtsbenchError(f"{path}: not a YAML file{'' if mark is None else f' (line {mark.line + 1})'}") from None
    if data is None:
        return {}
    if not isinstance(data, dict) or not all(isinstance(k, str) for k in data):
        raise DtsbenchError(f"{path}: a config file is a mapping of TrainConfig fields to values "
                            f"(known: {', '.join(FIELDS)})")
    for key in PATH_FIELDS:
        value = data.get(key)
        if isinstance(value, str) and value and not os.path.isabs(value):
            data[key] = os.path.normpath(os.path.join(path.parent, value))
    return data


def parse_settings(items: "list[str] | None") -> list[tuple[str, Any, str]]:
    """``["lr=1e-5", "flip=false"]`` -> (key, value, how it was given) triples."""
    from dtsbench.plugins import parse_value
    out = []
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise DtsbenchError(f"--set {item!r}: write it as KEY=VALUE (KEY one of {', '.join(FIELDS)})")
        out.append((key.strip(), parse_value(value.strip()), f"--set {item}"))
    return out


def from_values(values: "list[tuple[str, Any, str]]") -> tuple[TrainConfig, dict[str, str]]:
    """A TrainConfig from (key, value, where) triples in order (a later one overrides an earlier
    one of the same key), and where each field given was given (for ``check``'s messages)."""
    kw = {key: coerce(key, value, src) for key, value, src in values}
    return TrainConfig(**kw), {key: src for key, _, src in values}


def _at_least(lo: int):
    return (lambda v: v >= lo), f"must be at least {lo}"


def _share(hi: float = 1.0, open_end: bool = False):
    return ((lambda v: 0.0 <= v < hi) if open_end else (lambda v: 0.0 <= v <= hi),
            f"must be in [0, {hi:g}{')' if open_end else ']'}")


RULES = {
    **{name: _at_least(1) for name in ("epochs", "steps", "batch_size", "max_frames", "max_val_frames",
                                       "checkpoint_every", "val_every", "threads", "yaw_views")},
    "crop_width": _at_least(8), "seed": _at_least(0),
    **{name: ((lambda v: math.isfinite(v) and v > 0), "must be a finite number > 0")
       for name in ("lr", "max_minutes", "lr_drop_factor", "distill_weight")},
    "l2": ((lambda v: math.isfinite(v) and v >= 0), "must be a finite number >= 0"),
    **{name: _share() for name in ("object_crop_prob", "lr_drop_at", "real_masks")},
    **{name: _share(open_end=True) for name in ("dropout", "val_fraction")},
    "real_share": _share(0.95), "weight_ema": ((lambda v: 0.0 <= v < 1.0), "must be 0 (off) or a decay in (0, 1)"),
}
"""field -> (whether a value other than None is acceptable, what is asked of it)."""


def check(cfg: TrainConfig, where: Mapping[str, str] | None = None) -> TrainConfig:
    """``cfg`` if every value is in range, else a one-line DtsbenchError naming the first bad one,
    after where it was given (``where``: an option, a ``--set`` item, a config file)."""
    where = where or {}

    def fail(name: str, rule: str):
        given = f"{where[name]}: " if name in where else ""
        raise DtsbenchError(f"{given}{name} = {getattr(cfg, name)!r} {rule}")
    for name, (ok, rule) in RULES.items():
        if getattr(cfg, name) is not None and not ok(getattr(cfg, name)):
            fail(name, rule)
    if isinstance(cfg.view, str):
        from dtsbench.projection import VIEWS
        if cfg.view not in VIEWS:
            fail("view", f"is not a view; known: {', '.join(VIEWS)}")
    from dtsbench.segmenters.dblidarnet.net import PRESETS
    if cfg.preset not in PRESETS:
        fail("preset", f"is not a preset; known: {', '.join(PRESETS)}")
    spec = cfg.class_weights.strip().lower()
    if spec not in NAMED_CLASS_WEIGHTS:
        try:
            numbers = [float(x) for x in spec.split(",")]
        except ValueError:
            fail("class_weights", f"is not one of {', '.join(NAMED_CLASS_WEIGHTS)} or numbers a,b,c,d")
        if not all(math.isfinite(x) and x >= 0 for x in numbers):
            fail("class_weights", "must be finite numbers >= 0")
    return cfg
