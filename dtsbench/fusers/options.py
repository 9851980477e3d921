"""Option parsing and input checks shared by the built-in fusers (options may arrive as text)."""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from dtsbench.scan import Scan

_OFF = {"none", "null", "off", "false", "no", ""}


def as_float(value: Any, name: str, *, positive: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or (positive and not v > 0):
        raise ValueError(f"{name} must be a {'positive ' if positive else ''}finite number, got {value!r}")
    return v


def as_optional_bound(value: Any, name: str) -> float | None:
    """A positive bound, or None for "no bound" (None, False, 0, inf, "none", "off")."""
    if value is None or value is False or (isinstance(value, str) and value.strip().lower() in _OFF):
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number or 'none', got {value!r}") from None
    if v == 0 or math.isinf(v):
        return None
    if not v > 0:
        raise ValueError(f"{name} must be a positive number or 'none', got {value!r}")
    return v


def as_prior(value: Any) -> "str | float | list[float]":
    """'uniform', one probability, or one per class (a list, or text such as '0.7,0.1,0.1,0.1')."""
    if isinstance(value, str):
        text = value.strip().lower()
        if text == "uniform":
            return "uniform"
        try:
            parts = [float(p) for p in text.strip("[]()").split(",") if p.strip()]
        except ValueError:
            raise ValueError(f"prior must be 'uniform', a probability or one per class, got {value!r}") from None
        return parts[0] if len(parts) == 1 else parts
    if isinstance(value, (int, float)):
        return float(value)
    return [float(v) for v in value]


def as_int(value: Any, name: str, minimum: int = 1) -> int:
    try:
        v = int(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an integer, got {value!r}") from None
    if v != float(value) or v < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return v


def check_probs(scan: Scan, probs: np.ndarray) -> np.ndarray:
    """The segmenter's (N, C) probabilities as float32, checked against the scan."""
    probs = np.asarray(probs)
    if probs.ndim != 2 or probs.shape[0] != len(scan):
        raise ValueError(f"probs must be (N, C) with N = {len(scan)} points, got {probs.shape}")
    return probs.astype(np.float32, copy=False)


def take_rows(a: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``a[idx]`` for a C-contiguous (N, C) array, as one gather of C-wide records (several times
    faster than numpy's row fancy-indexing for small C)."""
    a = np.ascontiguousarray(a)
    if not len(a) or not a.shape[1]:   # an empty previous scan (every match is -1), or no columns
        return np.zeros((len(idx), a.shape[1]), a.dtype)
    rec = a.view(np.dtype((np.void, a.shape[1] * a.itemsize))).reshape(-1)
    return rec.take(idx).view(a.dtype).reshape(len(idx), a.shape[1])


def row_sum(a: np.ndarray) -> np.ndarray:
    """Sum over the (few) columns of an (N, C) array, column by column (numpy's axis-1
    reduction is slow for small C)."""
    s = a[:, 0].copy()
    for c in range(1, a.shape[1]):
        s += a[:, c]
    return s
