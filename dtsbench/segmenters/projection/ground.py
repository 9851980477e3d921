"""Ground labelling on a range image: flat column runs seed a smooth local ground-height map.

The method is a vectorised variant of the column-wise angle test of Bogoslavskyi & Stachniss
("Fast range image-based segmentation of sparse 3D laser scans", 2016/17):

1. In every column of the range image, each return is paired with the nearest return below it
   (the next lower laser that hit something). The inclination of the segment joining them,
   ``atan2(|dz|, |d rho|)`` with ``rho`` the horizontal distance, is the pixel's slope; a pixel is
   *flat* when the slope is under ``max_slope_deg`` or the height step is under ``step_tol``
   (close to the sensor successive rings lie centimetres apart and noise dominates the angle).
   The lowest return of a column takes the slope towards the return above it.
2. Seeds: the flat run that starts at the lowest return of each column and climbs until the
   first steep step (a cumulative count along the column from the bottom). A car side, a wall
   or a trunk ends the run, so roofs and canopies never seed.
3. A Cartesian grid of ``cell_size`` metres gets the mean seed height per cell; cells without a
   seed take the value of the nearest seeded cell (Euclidean distance transform), and the map
   is smoothed by a small minimum filter (a roof-height cell next to road cells takes the road).
4. A return is ground when it lies less than ``height_tol`` above the map and is flat, or less
   than ``steep_height_tol`` above it when it is not (the foot of a wall, a wheel or a leg
   stays with its object). Steps 3-4 are repeated ``refine`` times with all ground returns as
   seeds, which reaches road behind objects and gently sloping terrain.

Everything is whole-array numpy / scipy.ndimage; there is no loop over pixels or points.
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
        ix = _cell(x, self.half_extent, self.cell_size, g)
        iy = _cell(y, self.half_extent, self.cell_size, g)
        ix *= g
        ix += iy
        return self.heights.reshape(-1).take(ix)


def _cell(v: np.ndarray, half_extent: float, cell_size: float, g: int) -> np.ndarray:
    """Grid index along one axis, clamped to 0..g-1 (int64, same shape as ``v``; NaN -> 0)."""
    t = (v + half_extent) * (1.0 / cell_size)
    np.fmax(t, 0, out=t)  # fmax/fmin drop NaN in favour of the bound
    np.fmin(t, g - 1, out=t)
    return t.astype(np.int64)


def _lower_neighbour(mask: np.ndarray) -> np.ndarray:
    """(H, W) row index of the nearest valid pixel strictly below each pixel; H where none."""
    h = mask.shape[0]
    rows = np.where(mask, np.arange(h)[:, None], h)
    # Minimum over the rows below: reverse cumulative minimum, shifted by one row.
    below = np.minimum.accumulate(rows[::-1], axis=0)[::-1]
    out = np.full_like(rows, h)
    out[:-1] = below[1:]
    return out


def _upper_neighbour(mask: np.ndarray) -> np.ndarray:
    """(H, W) row index of the nearest valid pixel strictly above each pixel; -1 where none."""
    h = mask.shape[0]
    rows = np.where(mask, np.arange(h)[:, None], -1)
    above = np.maximum.accumulate(rows, axis=0)
    out = np.full_like(rows, -1)
    out[1:] = above[:-1]
    return out


def flat_pixels(
    z: np.ndarray, rho: np.ndarray, mask: np.ndarray, max_slope_deg: float, step_tol: float
) -> np.ndarray:
    """(H, W) bool: valid pixels whose step to the next lower return in their column is flat.

    ``z`` and ``rho`` (H, W): height and horizontal distance of each pixel's return.
    """
    h = mask.shape[0]
    below = _lower_neighbour(mask)
    above = _upper_neighbour(mask)
    # The lowest return of a column looks upwards instead.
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
    # Going up from the bottom row, a pixel stays in the run while every valid pixel below it
    # (itself included) is flat; empty pixels neither break nor extend the run.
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


def ground_map(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, cell_size: float, half_extent: float, min_filter: int
) -> GroundMap:
    """A ground-height map from seed returns (x, y, z) (1-D arrays, any length; empty -> z = 0)."""
    g = int(np.ceil(2 * half_extent / cell_size))
    flat_idx = _cell(x, half_extent, cell_size, g) * g + _cell(y, half_extent, cell_size, g)
    sum_z = np.bincount(flat_idx, weights=z, minlength=g * g).reshape(g, g)
    count = np.bincount(flat_idx, minlength=g * g).reshape(g, g)
    return GroundMap(_fill_grid(sum_z, count, min_filter), cell_size, half_extent)


def label_ground(
    xyz: np.ndarray,
    mask: np.ndarray,
    *,
    max_slope_deg: float = 10.0,
    step_tol: float = 0.05,
    height_tol: float = 0.25,
    cell_size: float = 1.0,
    half_extent: float = 80.0,
    min_filter: int = 3,
    refine: int = 1,
    steep_height_tol: float = 0.1,
) -> tuple[np.ndarray, GroundMap]:
    """Ground pixels of a range image and the local ground-height map.

    ``xyz`` (H, W, 3) per-pixel coordinates, ``mask`` (H, W) valid pixels.
    Returns ((H, W) bool ground, GroundMap).
    """
    x = np.ascontiguousarray(xyz[..., 0])
    y = np.ascontiguousarray(xyz[..., 1])
    z = np.ascontiguousarray(xyz[..., 2])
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
