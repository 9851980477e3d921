"""Per-segment shape features: footprint extents, heights above ground, surface roughness.

All statistics are computed for every segment at once (``np.bincount`` sums and unbuffered
``np.maximum.at`` / ``np.minimum.at`` reductions); nothing loops over segments or points.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SegmentFeatures:
    """Per-segment features, each (S,) float64.

    count   points in the segment
    length  larger extent of the footprint along its principal axes (m)
    width   smaller extent (m)
    top     highest point above the segment's mean local ground height (m)
    bottom  lowest point above it (m)
    rough   share of the segment's points whose pixel lies on a rough surface (0..1)
    """

    count: np.ndarray
    length: np.ndarray
    width: np.ndarray
    top: np.ndarray
    bottom: np.ndarray
    rough: np.ndarray


def surface_roughness(rng: np.ndarray, seg: np.ndarray, tol: float) -> np.ndarray:
    """(H, W) int8 per pixel: 1 rough, 0 smooth, -1 undefined.

    A pixel is *rough* when the second difference of range along its row,
    ``|r[c-1] + r[c+1] - 2 r[c]|``, exceeds ``tol`` metres; it is defined only where the pixel
    and both row neighbours belong to the same segment. Smooth surfaces (car bodies, walls)
    give a few centimetres; foliage tens of centimetres.
    """
    out = np.full(rng.shape, -1, np.int8)
    if rng.shape[1] < 3:
        return out
    mid = seg[:, 1:-1]
    same = (mid >= 0) & (seg[:, :-2] == mid) & (seg[:, 2:] == mid)
    d2 = np.abs(rng[:, :-2] + rng[:, 2:] - 2.0 * rng[:, 1:-1])
    out[:, 1:-1] = np.where(same, (d2 > tol).astype(np.int8), np.int8(-1))
    return out


def segment_features(
    xyz: np.ndarray, ground_z: np.ndarray, rough: np.ndarray, seg: np.ndarray, num: int
) -> SegmentFeatures:
    """Features of ``num`` segments from their points.

    ``xyz`` (M, 3) points, ``ground_z`` (M,) ground height under each, ``rough`` (M,) the
    roughness flag of each point's pixel (1, 0, -1 undefined), ``seg`` (M,) segment id in
    0..num-1. Heights above ground use each segment's mean ground height.
    """
    x = xyz[:, 0].astype(np.float64)
    y = xyz[:, 1].astype(np.float64)
    z = xyz[:, 2].astype(np.float64)
    count = np.bincount(seg, minlength=num).astype(np.float64)
    safe = np.maximum(count, 1.0)
    mx = np.bincount(seg, x, num) / safe
    my = np.bincount(seg, y, num) / safe
    dx = x - mx[seg]
    dy = y - my[seg]
    sxx = np.bincount(seg, dx * dx, num)
    syy = np.bincount(seg, dy * dy, num)
    sxy = np.bincount(seg, dx * dy, num)
    # Principal axis of each footprint (closed form for a 2x2 symmetric matrix).
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    c, s = np.cos(theta)[seg], np.sin(theta)[seg]
    u = dx * c + dy * s
    v = dy * c - dx * s

    def reduce(a: np.ndarray, fn: np.ufunc) -> np.ndarray:
        # Unbuffered ufunc.at: one pass over the points, no sort (fast in numpy >= 1.25).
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
    return SegmentFeatures(
        count=count,
        length=np.maximum(ext_u, ext_v),
        width=np.minimum(ext_u, ext_v),
        top=reduce(z, np.maximum) - g,
        bottom=reduce(z, np.minimum) - g,
        rough=n_rough / np.maximum(n_defined, 1.0),
    )
