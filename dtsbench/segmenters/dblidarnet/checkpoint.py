"""DBLiDARNet checkpoints: one file holds the weights and everything needed to use them.

A checkpoint is a ``torch.save``d dict::

    format      "dtsbench-dblidarnet"        (anything else is refused)
    version     1
    config      DBLiDARNetConfig.to_dict()   (architecture, ablation switches)
    classes     {"name": class-set name, "names": [...]}
    view        the range-image View's fields (height, width, fov_up_deg, fov_down_deg, hfov_deg, name)
    norm        {"mean": [5 floats], "std": [5 floats]}: input normalisation, per channel
    state_dict  the network's tensors (float32, or float16 for a shipped file)
    meta        free-form training record (data, frames, steps, recipe, validation IoU ...)
    optimizer, progress, ema_state_dict   (optional, ``TRAINING_STATE``) the optimiser state, where
                training stopped ({"step", "epoch", "rng"}) and the weights' moving average

Files are written atomically. Loading never unpickles arbitrary objects (``weights_only=True``);
every fault is a one-line ``CheckpointError`` naming the file.
"""
from __future__ import annotations

import os
import pickle
import zipfile
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from dtsbench.errors import CheckpointError

FORMAT = "dtsbench-dblidarnet"
VERSION = 1
_REQUIRED = ("config", "classes", "view", "norm", "state_dict")


def save(path: "str | os.PathLike[str]", model: torch.nn.Module, *, classes, view, norm: dict,
         meta: dict | None = None, optimizer: dict | None = None, progress: dict | None = None,
         half: bool = False, extra: dict | None = None) -> Path:
    """Write a checkpoint for ``model`` (a DBLiDARNet); ``half`` stores float tensors as float16;
    ``extra`` adds entries (e.g. a training run's averaged weights, ``ema_state_dict``)."""
    cpu = {k: v.detach().to("cpu") for k, v in model.state_dict().items()}
    state = {k: (v.half() if half and v.is_floating_point() else v).clone() for k, v in cpu.items()}
    obj: dict[str, Any] = {
        "format": FORMAT, "version": VERSION, "config": model.config.to_dict(),
        "classes": {"name": classes.name, "names": list(classes.names)}, "view": asdict(view),
        "norm": {"mean": [float(x) for x in norm["mean"]], "std": [float(x) for x in norm["std"]]},
        "state_dict": state, "meta": meta or {}}
    obj.update({k: v for k, v in (("optimizer", optimizer), ("progress", progress)) if v is not None})
    obj.update(extra or {})
    return save_obj(path, obj)


TRAINING_STATE = ("optimizer", "progress", "ema_state_dict")
"""The entries only ``dtsbench train --resume`` reads: wrong for weights a tool has changed."""


def weights_only(obj: dict) -> dict:
    """A shallow copy of a checkpoint dict without its training state (``TRAINING_STATE``)."""
    return {k: v for k, v in obj.items() if k not in TRAINING_STATE}


def save_obj(path: "str | os.PathLike[str]", obj: dict) -> Path:
    """Write a checkpoint dict as it is (e.g. one ``load`` read and a tool changed), atomically."""
    path = Path(path)
    missing = [k for k in ("format", "version", *_REQUIRED) if k not in obj]
    if missing:
        raise CheckpointError(f"{path}: refusing to write a checkpoint without {', '.join(missing)}")
    from dtsbench.runtime.atomic import atomic_write_with
    return atomic_write_with(path, lambda tmp: torch.save(obj, tmp))


def load(path: "str | os.PathLike[str]") -> dict:
    """Read and validate a checkpoint dict (tensors on CPU); CheckpointError on any fault."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such checkpoint file")
    if not path.is_file():
        raise CheckpointError(f"{path}: not a file")
    if not zipfile.is_zipfile(path):
        raise CheckpointError(f"{path}: not a PyTorch checkpoint (not a torch.save zip archive)")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise CheckpointError(f"{path}: not a DBLiDARNet checkpoint (holds objects other than tensors and plain "
                              "data; refused without unpickling them)") from None
    except Exception as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise CheckpointError(f"{path}: not a readable PyTorch checkpoint "
                              f"({type(exc).__name__}{': ' + reason[:120] if reason else ''})") from None
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a DBLiDARNet checkpoint (no '{FORMAT}' format tag)")
    if obj.get("version") != VERSION:
        raise CheckpointError(f"{path}: DBLiDARNet checkpoint version {obj.get('version')!r}, "
                              f"this dtsbench reads {VERSION}")
    missing = [k for k in _REQUIRED if k not in obj]
    if missing:
        raise CheckpointError(f"{path}: DBLiDARNet checkpoint lacks {', '.join(missing)}")
    _check_fields(obj, path)
    return obj


def _check_fields(obj: dict, path: Path) -> None:
    """Refuse a checkpoint whose fields have the wrong shape, naming the field."""

    def bad(field: str, want: str, got: object) -> CheckpointError:
        text = type(got).__name__ if not isinstance(got, (str, int, float)) else repr(got)
        return CheckpointError(f"{path}: bad '{field}' in the checkpoint: expected {want}, got {text[:60]}")

    def numbers(value: object) -> bool:
        return isinstance(value, (list, tuple)) and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                        for v in value)

    for key in ("config", "classes", "norm", "state_dict", "view"):
        if key in obj and not isinstance(obj[key], dict):
            raise bad(key, "a mapping", obj[key])
    names = obj.get("classes", {}).get("names")
    if not isinstance(names, (list, tuple)) or not names or not all(isinstance(n, str) for n in names):
        raise bad("classes.names", "a list of class names", names)
    norm = obj.get("norm", {})
    for key in ("mean", "std"):
        if not numbers(norm.get(key)):
            raise bad(f"norm.{key}", "a list of numbers (one per input channel)", norm.get(key))
    for key, value in obj.get("state_dict", {}).items():
        if not isinstance(value, torch.Tensor):
            raise bad(f"state_dict.{key}", "a tensor", value)


def build_model(obj: dict, path: "str | os.PathLike[str]" = "<checkpoint>") -> torch.nn.Module:
    """The DBLiDARNet a loaded checkpoint describes, with its weights (float32, eval mode)."""
    from dtsbench.segmenters.dblidarnet.net import DBLiDARNet, DBLiDARNetConfig
    try:
        cfg = DBLiDARNetConfig.from_dict(dict(obj["config"]))
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: bad DBLiDARNet config in checkpoint: {exc}") from None
    model = DBLiDARNet(cfg.in_channels, cfg.num_classes, cfg)
    state = {k: v.float() if v.is_floating_point() else v for k, v in obj["state_dict"].items()}
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0]
        raise CheckpointError(f"{path}: weights do not fit the stored architecture ({first[:160]})") from None
    return model.eval()


def view_of(obj: dict, path: "str | os.PathLike[str]" = "<checkpoint>"):
    """The range-image View stored in a checkpoint."""
    from dtsbench.projection import View
    try:
        return View(**obj["view"])
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: bad view in checkpoint: {exc}") from None


def check_compatible(obj: dict, path, *, view=None, num_classes: int | None = None) -> None:
    """Refuse a checkpoint made for another view or class count than the caller needs."""
    if num_classes is not None and len(obj["classes"]["names"]) != num_classes:
        raise CheckpointError(f"{path}: checkpoint has {len(obj['classes']['names'])} classes "
                              f"({', '.join(obj['classes']['names'])}), {num_classes} needed")
    stored = None if view is None else view_of(obj, path)
    if stored is not None and stored != view:
        raise CheckpointError(f"{path}: checkpoint is for view {stored.name or stored} ({stored.height}x"
                              f"{stored.width}), not {view.name or view} ({view.height}x{view.width})")
