"""Per-segment shape features: footprint extents, heights above ground, surface roughness, for
every segment at once (``np.bincount`` sums, unbuffered ``ufunc.at`` reductions).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SegmentFeatures:
    """Per-segment features, each (S,) float64."""

    count: np.ndarray  # points in the segment
    length: np.ndarray  # larger extent of the footprint along its principal axes (m)
    width: np.ndarray  # smaller extent (m)
    top: np.ndarray  # highest point above the segment's mean local ground height (m)
    bottom: np.ndarray  # lowest point above it (m)
    rough: np.ndarray  # share of the segment's points whose pixel lies on a rough surface (0..1)


def surface_roughness(rng: np.ndarray, seg: np.ndarray, tol: float) -> np.ndarray:
    """(H, W) int8 per pixel: 1 rough (``|r[c-1] + r[c+1] - 2 r[c]| > tol`` metres along the row:
    foliage, not car bodies or walls), 0 smooth, -1 undefined (a row neighbour in another segment)."""
    out = np.full(rng.shape, -1, np.int8)
    if rng.shape[1] < 3:
        return out
    mid = seg[:, 1:-1]
    same = (mid >= 0) & (seg[:, :-2] == mid) & (seg[:, 2:] == mid)
    d2 = np.abs(rng[:, :-2] + rng[:, 2:] - 2.0 * rng[:, 1:-1])
    out[:, 1:-1] = np.where(same, (d2 > tol).astype(np.int8), np.int8(-1))
    return out


def segment_features(xyz: np.ndarray, ground_z: np.ndarray, rough: np.ndarray, seg: np.ndarray,
                     num: int) -> SegmentFeatures:
    """Features of ``num`` segments from their (M, 3) points ``xyz``, the ground height under each,
    their pixels' roughness flags and their segment ids ``seg`` (0..num-1); heights are above each
    segment's mean ground height."""
    x, y, z = (xyz[:, k].astype(np.float64) for k in range(3))
    count = np.bincount(seg, minlength=num).astype(np.float64)
    safe = np.maximum(count, 1.0)
    dx, dy = x - (np.bincount(seg, x, num) / safe)[seg], y - (np.bincount(seg, y, num) / safe)[seg]
    sxx, syy, sxy = (np.bincount(seg, a, num) for a in (dx * dx, dy * dy, dx * dy))
    # Principal axis of each footprint (closed form for a 2x2 symmetric matrix).
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    c, s = np.cos(theta)[seg], np.sin(theta)[seg]
    u, v = dx * c + dy * s, dy * c - dx * s

    def reduce(a: np.ndarray, fn: np.ufunc) -> np.ndarray:
        # unbuffered ufunc.at: one pass over the points, no sort
        out = np.full(num, -np.inf if fn is np.maximum else np.inf)
        fn.at(out, seg, a)
        out[count == 0] = 0.0
        return out

    ext_u = reduce(u, np.maximum) - reduce(u, np.minimum)
    ext_v = reduce(v, np.maximum) - reduce(v, np.minimum)
    g = np.bincount(seg, ground_z.astype(np.float64), num) / safe
    defined = rough >= 0
    n_rough = np.bincount(seg[defined], (rough[defined] == 1).astype(np.float64), num)
    n_defined = np.bincount(seg[defined], minlength=num).astype(np.float64)
    return SegmentFeatures(count=count, length=np.maximum(ext_u, ext_v), width=np.minimum(ext_u, ext_v),
                           top=reduce(z, np.maximum) - g, bottom=reduce(z, np.minimum) - g,
                           rough=n_rough / np.maximum(n_defined, 1.0))
