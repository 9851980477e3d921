"""Is the gain real? Paired bootstrap confidence intervals of IoU and of gains over ``none``.

``ScanCounts`` (a scorer) records each labelled scan's intersections and unions; ``attach_intervals``
resamples the units with the same seeded draws for every fuser. The fields: ``docs/predictions.md``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from dtsbench.labels import ClassSet
from dtsbench.metrics.confusion import ratio, scored_classes

RESAMPLES = 1000
SEED = 0
LEVEL = 0.95


def scan_iu(gt: np.ndarray, pred: np.ndarray, c: int) -> tuple[np.ndarray, np.ndarray]:
    """(C,) intersections and unions of one scan (ground truth < 0 is ignored)."""
    ok = gt >= 0
    g, p = gt[ok], np.asarray(pred)[ok]
    inter = np.bincount(g[g == p], minlength=c)
    return inter, np.bincount(g, minlength=c) + np.bincount(p, minlength=c) - inter


@dataclass
class Counts:
    """Per-scan intersections and unions ((S, C) int64) and each scan's sequence; ``+`` appends."""

    sequence: list[str] = field(default_factory=list)
    inter: list[list[int]] = field(default_factory=list)
    union: list[list[int]] = field(default_factory=list)

    def __add__(self, other: "Counts") -> "Counts":
        return Counts(self.sequence + other.sequence, self.inter + other.inter, self.union + other.union)


class ScanCounts:
    """Scorer: every labelled scan's intersections and unions per fuser, for the bootstrap."""

    name = "scan_counts"

    def reset(self, sequence: str, classes: ClassSet, fusers: Sequence[str]) -> None:
        self._seq, self._c = sequence, classes.num_classes
        self._counts = {f: Counts() for f in fusers}

    def update(self, out) -> None:
        gt = out.frame.labels
        if gt is None:
            return
        for f, acc in self._counts.items():
            i, u = scan_iu(gt, out.step.labels[f], self._c)
            acc.sequence.append(self._seq)
            acc.inter.append(i.tolist())
            acc.union.append(u.tolist())

    def state(self) -> dict[str, Counts]:
        return dict(self._counts)

    @staticmethod
    def fields(r: Counts, classes: ClassSet) -> dict[str, Any]:
        return {"scan_counts": {"sequence": r.sequence, "intersection": r.inter, "union": r.union}}

    @staticmethod
    def restore(record: Mapping[str, Any]) -> Counts | None:
        sc = record.get("scan_counts")
        return None if sc is None else Counts(list(sc["sequence"]), list(sc["intersection"]), list(sc["union"]))


def resample_weights(units: int, resamples: int = RESAMPLES, seed: int = SEED) -> np.ndarray:
    """(B, units) how often each unit is drawn in each of ``resamples`` bootstrap samples."""
    idx = np.random.default_rng(seed).integers(0, units, size=(resamples, units))
    flat = (idx + units * np.arange(resamples)[:, None]).ravel()
    return np.bincount(flat, minlength=resamples * units).reshape(resamples, units).astype(np.float64)


def _miou(iou: np.ndarray, scored: Sequence[int]) -> np.ndarray:
    sub = iou[..., list(scored)]
    n = np.sum(~np.isnan(sub), axis=-1)
    return np.where(n > 0, np.nansum(sub, axis=-1) / np.maximum(n, 1), np.nan)


def _interval(samples: np.ndarray, level: float) -> list:
    """[lo, hi] percentiles along axis 0 (None where a resample had no such class)."""
    a = (1.0 - level) / 2.0
    cols = samples[:, None] if samples.ndim == 1 else samples
    return [None if np.isnan(c).any() else [float(np.quantile(c, a)), float(np.quantile(c, 1 - a))] for c in cols.T]


def intervals(counts: Mapping[str, tuple[np.ndarray, np.ndarray]], base: str | None, scored: Sequence[int],
              resamples: int = RESAMPLES, seed: int = SEED, level: float = LEVEL,
              groups: Sequence[str] | None = None) -> dict[str, dict[str, Any]]:
    """{fuser: {"iou": [[lo, hi] | None per class], "miou": ..., "gain": ..., "miou_gain": ...}} from each
    fuser's (S, C) per-scan counts; the units are the scans, or the ``groups`` (sequences) when several."""
    keys = list(dict.fromkeys(groups)) if groups is not None and len(set(groups)) > 1 else None
    if keys is not None:
        m = (np.asarray(groups)[None, :] == np.asarray(keys)[:, None]).astype(np.float64)  # (G, S)
    units = len(keys) if keys is not None else len(next(iter(counts.values()))[0])   # the groups or the scans
    w = resample_weights(units, resamples, seed)
    iou = {}
    for f, (i, u) in counts.items():
        i, u = np.asarray(i, np.float64), np.asarray(u, np.float64)
        if keys is not None:
            i, u = m @ i, m @ u
        iou[f] = ratio(w @ i, w @ u)   # (B, C)
    out = {}
    for f, s in iou.items():
        r: dict[str, Any] = {"iou": _interval(s, level), "miou": _interval(_miou(s, scored), level)[0]}
        if base is not None and f != base and base in iou:
            r["gain"] = _interval(s - iou[base], level)
            r["miou_gain"] = _interval(_miou(s, scored) - _miou(iou[base], scored), level)[0]
        out[f] = r
    out["_meta"] = {"resamples": int(resamples), "seed": int(seed), "level": float(level),
                    "unit": "sequence" if keys is not None else "scan", "units": int(units)}
    return out


def attach_intervals(records: list[dict], classes: ClassSet, resamples: int = RESAMPLES, seed: int = SEED,
                     level: float = LEVEL) -> None:
    """Give every record of one group (one sequence's, or the totals) that has ``scan_counts``
    its intervals, the gains over fuser ``none`` (else the first) paired."""
    recs = [r for r in records if (r.get("scan_counts") or {}).get("union")]
    if not recs:
        return
    fusers = [r["fuser"] for r in recs]
    base = "none" if "none" in fusers else fusers[0]
    counts = {r["fuser"]: (r["scan_counts"]["intersection"], r["scan_counts"]["union"]) for r in recs}
    ci = intervals(counts, base, scored_classes(classes), resamples, seed, level,
                   groups=recs[0]["scan_counts"]["sequence"])
    names = list(classes.names)
    for r in recs:
        c = ci[r["fuser"]]
        r["iou_ci"], r["miou_ci"] = dict(zip(names, c["iou"])), c["miou"]
        if "gain" in c:
            r["gain_ci"], r["miou_gain_ci"] = dict(zip(names, c["gain"])), c["miou_gain"]
        r["bootstrap"] = {**ci["_meta"], "base": base}


def excludes_zero(ci: Sequence[float] | None) -> bool:
    return ci is not None and (ci[0] > 0 or ci[1] < 0)
