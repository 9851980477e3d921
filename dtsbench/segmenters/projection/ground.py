"""Ground labelling on a range image: flat column runs seed a smooth local ground-height map.

A vectorised variant of Bogoslavskyi & Stachniss's column-wise angle test (docs/segmenters.md, the
projection baseline's step 2): each column's lowest flat run seeds a mean-height grid; a return is
ground when close enough above it (closer when steep); the map is refitted ``refine`` times.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage


@dataclass(frozen=True)
class GroundMap:
    """A local ground-height map on a Cartesian grid centred on the sensor."""

    heights: np.ndarray  # (G, G) float32 ground z per cell
    cell_size: float
    half_extent: float

    def height_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground z under each (x, y), clamped to the grid's border cells."""
        g = self.heights.shape[0]
        ix, iy = (_cell(v, self.half_extent, self.cell_size, g) for v in (x, y))
        ix *= g
        ix += iy
        return self.heights.reshape(-1).take(ix)


def _cell(v: np.ndarray, half_extent: float, cell_size: float, g: int) -> np.ndarray:
    """Grid index along one axis, clamped to 0..g-1 (int64, same shape as ``v``; NaN -> 0)."""
    t = (v + half_extent) * (1.0 / cell_size)
    np.fmax(t, 0, out=t)  # fmax/fmin drop NaN in favour of the bound
    np.fmin(t, g - 1, out=t)
    return t.astype(np.int64)


def _neighbours(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) row indices of the nearest valid pixel strictly below each pixel (H where none) and
    strictly above it (-1 where none)."""
    h = mask.shape[0]
    rows = np.arange(h)[:, None]
    below, above = np.full(mask.shape, h, np.int64), np.full(mask.shape, -1, np.int64)
    below[:-1] = np.minimum.accumulate(np.where(mask, rows, h)[::-1], axis=0)[::-1][1:]
    above[1:] = np.maximum.accumulate(np.where(mask, rows, -1), axis=0)[:-1]
    return below, above


def flat_pixels(z: np.ndarray, rho: np.ndarray, mask: np.ndarray, max_slope_deg: float, step_tol: float) -> np.ndarray:
    """(H, W) bool: valid pixels whose step (height ``z``, horizontal distance ``rho``) to the next
    lower return in their column is flat."""
    h = mask.shape[0]
    below, above = _neighbours(mask)
    # the lowest return of a column looks upwards instead
    other = np.where(below < h, below, above)
    has_other = mask & (other >= 0)
    o = np.clip(other, 0, h - 1)
    dz = np.abs(z - np.take_along_axis(z, o, axis=0))
    drho = np.abs(rho - np.take_along_axis(rho, o, axis=0))
    flat = dz <= np.float32(np.tan(np.radians(max_slope_deg))) * drho
    flat |= dz < step_tol
    return flat & has_other


def bottom_runs(flat: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: the flat run climbing from each column's lowest return (empty pixels skipped)."""
    # a pixel stays in the run while every valid pixel below it (itself included) is flat
    bad = (mask & ~flat)[::-1]
    ok = np.cumsum(bad, axis=0) == 0
    return (ok[::-1]) & mask


def _fill_grid(sum_z: np.ndarray, count: np.ndarray, min_filter: int) -> np.ndarray:
    """Mean per cell; empty cells take their nearest filled cell; then a min filter."""
    have = count > 0
    mean = np.zeros(sum_z.shape, np.float64)
    mean[have] = sum_z[have] / count[have]
    if not have.any():
        return mean.astype(np.float32)
    if not have.all():
        _, (ix, iy) = ndimage.distance_transform_edt(~have, return_indices=True)
        mean = mean[ix, iy]
    if min_filter > 1:
        mean = ndimage.minimum_filter(mean, size=min_filter, mode="nearest")
    return mean.astype(np.float32)


def ground_map(x: np.ndarray, y: np.ndarray, z: np.ndarray, cell_size: float, half_extent: float,
               min_filter: int) -> GroundMap:
    """A ground-height map from seed returns (x, y, z) (1-D arrays, any length; empty -> z = 0)."""
    g = int(np.ceil(2 * half_extent / cell_size))
    flat_idx = _cell(x, half_extent, cell_size, g) * g + _cell(y, half_extent, cell_size, g)
    sum_z = np.bincount(flat_idx, weights=z, minlength=g * g).reshape(g, g)
    count = np.bincount(flat_idx, minlength=g * g).reshape(g, g)
    return GroundMap(_fill_grid(sum_z, count, min_filter), cell_size, half_extent)


def label_ground(xyz: np.ndarray, mask: np.ndarray, *, max_slope_deg: float = 10.0, step_tol: float = 0.05,
                 height_tol: float = 0.25, cell_size: float = 1.0, half_extent: float = 80.0,
                 min_filter: int = 3, refine: int = 1, steep_height_tol: float = 0.1,
                 ) -> tuple[np.ndarray, GroundMap]:
    """((H, W) bool ground pixels, the ground-height map) of a range image's per-pixel ``xyz``
    (H, W, 3) and valid ``mask``."""
    x, y, z = (np.ascontiguousarray(xyz[..., k]) for k in range(3))
    flat = flat_pixels(z, np.hypot(x, y), mask, max_slope_deg, step_tol)
    seeds = bottom_runs(flat, mask)
    gmap = ground_map(x[seeds], y[seeds], z[seeds], cell_size, half_extent, min_filter)
    tol = np.where(flat, np.float32(height_tol), np.float32(steep_height_tol))
    ground = np.zeros_like(mask)
    for it in range(refine + 1):
        ground = mask & (z - gmap.height_at(x, y) < tol)
        if it < refine:
            gmap = ground_map(x[ground], y[ground], z[ground], cell_size, half_extent, min_filter)
    return ground, gmap
