"""The projection baseline (``--segmenter projection``): a training-free segmenter from range-image
geometry and object sizes, no weights, no state, any scan: range image (``view``), ground removed
(``label_ground``), segments cut at range discontinuities (``range_segments``), each classified from its
size, height and roughness (``segment_features``, ``SIZE_PRIORS``, ``classify_segments``): the five
steps of docs/segmenters.md. Points on the ground, in no segment, outside the view or hidden behind
their pixel's return get ``[1, 0, 0, 0]``. Output: (N, 4) float32 over ``OBJECTS``.
"""
from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from dtsbench.errors import PluginError
from dtsbench.labels import OBJECTS
from dtsbench.scan import Scan
from dtsbench.segmenters.projection.range_segments import absorb_fragments, segment_range_image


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
    return (np.cumsum((mask & ~flat)[::-1], axis=0) == 0)[::-1] & mask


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
    (H, W, 3) and valid ``mask`` (step 2), by a vectorised variant of Bogoslavskyi & Stachniss's
    column-wise angle test: each column's lowest flat run seeds a mean-height grid; a return is
    ground when close enough above it (closer when steep); the map is refitted ``refine`` times."""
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

    ext_u, ext_v = (reduce(a, np.maximum) - reduce(a, np.minimum) for a in (u, v))
    g = np.bincount(seg, ground_z.astype(np.float64), num) / safe
    defined = rough >= 0
    n_rough = np.bincount(seg[defined], (rough[defined] == 1).astype(np.float64), num)
    n_defined = np.bincount(seg[defined], minlength=num).astype(np.float64)
    return SegmentFeatures(count=count, length=np.maximum(ext_u, ext_v), width=np.minimum(ext_u, ext_v),
                           top=reduce(z, np.maximum) - g, bottom=reduce(z, np.minimum) - g,
                           rough=n_rough / np.maximum(n_defined, 1.0))


@dataclass(frozen=True)
class SizePrior:
    """Intervals (low, high) of a class's *visible* size in metres and its rough share: an object
    may be seen from one side only (a car from behind shows about 1.6 m x 0.3 m)."""

    length: tuple[float, float]  # larger footprint extent
    width: tuple[float, float]  # smaller footprint extent
    top: tuple[float, float]  # highest point above the local ground
    bottom: tuple[float, float]  # lowest point above the local ground (after ground removal)
    rough: tuple[float, float] = (0.0, 1.0)  # share of the segment's pixels on a rough surface


SIZE_PRIORS: dict[str, SizePrior] = {
    "car": SizePrior(length=(1.3, 5.6), width=(0.0, 2.4), top=(1.2, 2.0), bottom=(-0.5, 0.5), rough=(0.0, 0.35)),
    # Limbs and clothing make people and riders rough in the range image: no roughness limit.
    "pedestrian": SizePrior(length=(0.35, 0.9), width=(0.0, 0.8), top=(1.0, 2.0), bottom=(-0.5, 0.5)),
    "cyclist": SizePrior(length=(0.9, 2.2), width=(0.0, 1.0), top=(1.3, 2.0), bottom=(-0.5, 0.5)),
}
"""Default intervals per object class (column order follows ``OBJECTS`` 1..3)."""


def soft_box(x: np.ndarray, lo: float, hi: float, softness: float) -> np.ndarray:
    """1 inside [lo, hi], a Gaussian fall-off of width ``softness`` (same unit as x) outside."""
    d = np.maximum(np.maximum(lo - x, x - hi), 0.0)
    return np.exp(-0.5 * (d / softness) ** 2)


def soft_box_relative(x: np.ndarray, lo: float, hi: float, softness: float) -> np.ndarray:
    """As ``soft_box`` on a log scale (``softness`` 0.2 = about 20 %); ``lo <= 0``: no lower limit."""
    xs = np.maximum(x, 1e-6)
    d = np.maximum(np.log(xs) - np.log(hi), 0.0)  # above hi
    if lo > 0:
        d = np.maximum(d, np.log(lo) - np.log(xs))
    return np.exp(-0.5 * (d / softness) ** 2)


def classify_segments(f: SegmentFeatures, priors: dict[str, SizePrior], *, softness: float,
                      size_softness: float, rough_softness: float, min_points: float,
                      background_weight: float, class_weights: tuple[float, float, float]) -> np.ndarray:
    """(S, 4) float64 probabilities over OBJECTS for segments with features ``f`` (step 5)."""
    conf = f.count**2 / (f.count**2 + min_points**2)
    scores = np.empty((f.count.size, 3))
    for k, name in enumerate(OBJECTS.names[1:]):
        p = priors[name]
        scores[:, k] = (soft_box_relative(f.length, *p.length, size_softness)
                        * soft_box_relative(f.width, *p.width, size_softness) * soft_box(f.top, *p.top, softness)
                        * soft_box(f.bottom, *p.bottom, softness) * soft_box(f.rough, *p.rough, rough_softness)
                        * conf * class_weights[k])
    total = background_weight + scores.sum(axis=1, keepdims=True)
    out = np.empty((f.count.size, 4))
    out[:, 1:] = scores / total
    out[:, 0] = background_weight / total[:, 0]
    return out


def _invalid(key: str, val: object, why: str) -> PluginError:
    return PluginError(f"projection segmenter: option {key} {why}, got {val!r}")


def _is_number(val: object) -> bool:
    return isinstance(val, numbers.Real) and not isinstance(val, bool) and bool(np.isfinite(val))


def _as_prior(name: str, val: object) -> SizePrior:
    """A SizePrior, or one from a mapping such as ``{"length": [1.3, 5.6], ...}`` (YAML, JSON)."""
    if isinstance(val, SizePrior):
        return val
    fields = ("length", "width", "top", "bottom", "rough")
    if isinstance(val, dict) and set(val) <= set(fields):
        try:
            return SizePrior(**{k: (float(v[0]), float(v[1])) for k, v in val.items()})
        except (TypeError, ValueError, IndexError, KeyError):
            pass
    raise _invalid(f"priors[{name!r}]", val, f"must map {', '.join(fields)} to [low, high] intervals")


_CHECKS = (
    (("ground_cell", "ground_height_tol", "ground_steep_tol", "max_gap", "softness", "size_softness",
      "rough_softness", "rough_tol"), lambda v: v > 0, "must be a number > 0"),
    (("ground_step_tol", "occlusion_tol", "min_points", "background_weight", "max_skip", "fragment_points",
      "fragment_radius", "fragment_window"), lambda v: v >= 0, "must be a number >= 0"),
    (("ground_slope_deg", "min_beta_deg"), lambda v: 0 < v < 90, "must be an angle in (0, 90) degrees"),
)
"""The numeric options, what each must be and the message when it is not."""

_COUNTS = ("max_skip", "fragment_points", "fragment_window")
"""The options that are whole numbers (of pixels or points); every other number is a float."""

_SCORING = ("softness", "size_softness", "rough_softness", "min_points", "background_weight", "class_weights")
"""The options ``classify_segments`` takes (step 5)."""


class ProjectionSegmenter:
    """Ground removal + range-image segmentation + size classification; no weights, no state.
    Keyword options (all optional): the parameters of docs/segmenters.md's five steps."""

    name = "projection"
    classes = OBJECTS
    stateless = True
    """Each scan's output depends on that scan alone: the evaluation may run scans at once."""

    def __init__(
        self, *, view: str = "full", ground_slope_deg: float = 10.0, ground_step_tol: float = 0.05,
        ground_height_tol: float = 0.25, ground_steep_tol: float = 0.1, ground_cell: float = 1.0,
        min_beta_deg: float = 10.0, max_gap: float = 1.0, max_skip: int = 2, fragment_points: int = 20,
        fragment_radius: float = 0.5, fragment_window: int = 2, occlusion_tol: float = 0.5,
        rough_tol: float = 0.05, softness: float = 0.15, size_softness: float = 0.2,
        rough_softness: float = 0.1, min_points: float = 10.0, background_weight: float = 0.4,
        class_weights: tuple[float, float, float] = (1.0, 0.8, 0.8), priors: dict[str, SizePrior] | None = None,
    ) -> None:
        from dtsbench.projection import VIEWS
        given = locals()  # the options by name, for the checks below
        if view not in VIEWS:
            raise _invalid("view", view, f"must be one of {', '.join(VIEWS)}")
        for keys, ok, why in _CHECKS:
            for key in keys:
                if not (_is_number(given[key]) and ok(given[key])):
                    raise _invalid(key, given[key], why)
                setattr(self, key, int(given[key]) if key in _COUNTS else float(given[key]))
        self.view = VIEWS[view]
        weights = list(class_weights) if isinstance(class_weights, (list, tuple)) else []
        if len(weights) != 3 or not all(_is_number(w) and w >= 0 for w in weights):
            raise _invalid("class_weights", class_weights, "must be three numbers >= 0 (car, ped., cyclist)")
        self.class_weights = tuple(float(w) for w in weights)
        table = dict(SIZE_PRIORS if priors is None else priors)
        missing = [c for c in OBJECTS.names[1:] if c not in table]
        if missing:
            raise _invalid("priors", sorted(table), f"lacks {', '.join(missing)}")
        self.priors = {name: _as_prior(name, val) for name, val in table.items()}

    def reset(self) -> None:
        """No state is kept between scans."""

    def segment(self, scan: Scan):
        """Steps 1-3: per point its segment id (-1: none) and its pixel's roughness flag (1 rough,
        0 smooth, -1 undefined), and the ground-height map."""
        from dtsbench.projection import project
        pts = scan.points
        proj = project(pts, self.view)
        xyz, rng = np.ascontiguousarray(proj.image[..., :3]), np.ascontiguousarray(proj.image[..., 4])
        ground, gmap = label_ground(xyz, proj.mask, max_slope_deg=self.ground_slope_deg,
                                    step_tol=self.ground_step_tol, height_tol=self.ground_height_tol,
                                    steep_height_tol=self.ground_steep_tol, cell_size=self.ground_cell)
        full_turn = self.view.full_turn
        seg = segment_range_image(xyz, rng, proj.mask & ~ground, ground, min_beta_deg=self.min_beta_deg,
                                  max_gap=self.max_gap, max_skip=self.max_skip, wrap=full_turn)
        seg = absorb_fragments(xyz, seg, self.fragment_points, self.fragment_radius, self.fragment_window, full_turn)
        rough = surface_roughness(rng, seg, self.rough_tol)
        # Each point reads its pixel (outside the view: a spare slot holding "no segment"), and takes
        # its segment only when about as far as the pixel's owner (one far behind hit something else).
        h, w = proj.mask.shape
        pix = np.where(proj.in_view, proj.rows.astype(np.int64) * w + proj.cols, h * w)
        seg_flat = np.append(seg.reshape(-1), -1)
        rng_flat = np.append(rng.reshape(-1), np.float32(np.nan))  # quiet NaN: never "near"
        rough_flat = np.append(rough.reshape(-1), np.int8(-1))
        r_pt = np.sqrt(np.einsum("ij,ij->i", pts[:, :3], pts[:, :3]))
        r_pix = rng_flat[pix]
        hidden = ~(np.abs(r_pt - r_pix) <= self.occlusion_tol + 0.02 * r_pix)
        return np.where(hidden, -1, seg_flat[pix]), rough_flat[pix], gmap

    def predict(self, scan: Scan) -> np.ndarray:
        """(N, 4) float32 probabilities over background, car, pedestrian, cyclist."""
        n = scan.points.shape[0]
        out = np.zeros((n, 4), np.float32)
        out[:, 0] = 1.0
        if n == 0:
            return out
        segment, rough, gmap = self.segment(scan)
        idx = np.flatnonzero(segment >= 0)
        if idx.size == 0:
            return out
        raw = segment[idx]
        # the segments that have points, numbered 0..S-1 (a lookup table, no sort)
        present = np.bincount(raw) > 0
        seg = (np.cumsum(present) - 1)[raw]
        xyz = scan.points[idx, :3]
        feats = segment_features(xyz, gmap.height_at(xyz[:, 0], xyz[:, 1]), rough[idx], seg, int(present.sum()))
        probs = classify_segments(feats, self.priors, **{key: getattr(self, key) for key in _SCORING}).astype(np.float32)
        probs /= probs.sum(axis=1, keepdims=True)  # rows sum to 1 to float32 precision
        out[idx] = probs[seg]
        return out
