"""The projection baseline: a training-free segmenter from range-image geometry and object sizes.

``--segmenter projection``. It needs no weights, keeps no state and runs on any scan:

1. **Project** the scan onto a range image (``dtsbench.projection``; option ``view``, by default
   the 360-degree 64 x 2048 "full" view).
2. **Remove the ground** (``ground.label_ground``): per range-image column, the flat run that
   climbs from the lowest return (slope to the next lower return under ``ground_slope_deg``, or
   a step under ``ground_step_tol`` metres) seeds a local ground-height map on a ``ground_cell``
   metre grid (empty cells from their nearest seeded cell, then a 3 x 3 minimum filter). A
   return is ground when it lies less than ``ground_height_tol`` above that map and is flat, or
   less than ``ground_steep_tol`` above it when it is steep (so the feet of cars and people
   stay with them).
3. **Cut objects apart** by range discontinuities (``range_segments``): connected components of
   the non-ground pixels over horizontal (wrapping around in azimuth) and vertical neighbour
   pairs whose Bogoslavskyi-Stachniss angle beta exceeds ``min_beta_deg`` and whose gap is
   under ``max_gap`` metres, looking past up to ``max_skip`` empty pixels but never across
   ground. Pixels of segments smaller than ``fragment_points`` join the nearest larger segment
   within ``fragment_window`` pixels and ``fragment_radius`` metres (roof rings seen at grazing
   angles).
4. **Describe** each segment, vectorised over segments (``segment_features``): point count,
   the extents of its footprint along its two principal axes (``length`` >= ``width``), its
   highest and lowest point above the local ground (``top``, ``bottom``), and the share of its
   pixels on a rough surface (second difference of range along the row over ``rough_tol``
   metres: foliage is rough, car bodies are smooth).
5. **Classify** each segment with soft scores. For every class (``SIZE_PRIORS``, option
   ``priors``) and feature there is an interval of plausible visible values; the likelihood is
   1 inside and falls off as a Gaussian outside: on a log scale with relative tolerance
   ``size_softness`` for the extents, by ``softness`` metres for the heights, by
   ``rough_softness`` for the roughness share. A class's score is the product of its
   likelihoods, a point-count confidence ``n^2 / (n^2 + min_points^2)`` and its
   ``class_weights`` entry (car, pedestrian, cyclist); next to a constant
   ``background_weight`` the scores become probabilities:
   ``p_c = s_c / (background_weight + sum_k s_k)``, background the rest.

Points on the ground, in no segment, outside the view, or hidden behind the return that owns
their pixel (range more than ``occlusion_tol`` + 2 % away from the owner's) get ``[1, 0, 0, 0]``.
Output: (N, 4) float32 over ``OBJECTS`` (background, car, pedestrian, cyclist), rows summing to 1.

The defaults were set by hand on the three labelled real SemanticKITTI scans of
``../shared/data/semantickitti`` and on a few simulated scans (not the benchmark's test split);
``scripts/eval_projection_baseline.py`` prints the per-class IoU and the time per scan.
"""
from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np

from dtsbench.errors import PluginError
from dtsbench.labels import OBJECTS
from dtsbench.scan import Scan
from dtsbench.segmenters.projection.ground import GroundMap, label_ground
from dtsbench.segmenters.projection.range_segments import absorb_fragments, segment_range_image
from dtsbench.segmenters.projection.segment_features import SegmentFeatures, segment_features, surface_roughness


@dataclass(frozen=True)
class SizePrior:
    """Intervals of a class's *visible* size (metres) and surface roughness.

    Intervals allow for an object seen from one side only (a car from behind shows about
    1.6 m x 0.3 m, from the side about 4.5 m, from a corner an L).
    """

    length: tuple[float, float]  # larger footprint extent
    width: tuple[float, float]  # smaller footprint extent
    top: tuple[float, float]  # highest point above the local ground
    bottom: tuple[float, float]  # lowest point above the local ground (after ground removal)
    rough: tuple[float, float] = (0.0, 1.0)  # share of the segment's pixels on a rough surface


SIZE_PRIORS: dict[str, SizePrior] = {
    "car": SizePrior(
        length=(1.3, 5.6), width=(0.0, 2.4), top=(1.2, 2.0), bottom=(-0.5, 0.5), rough=(0.0, 0.35)
    ),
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
    """As ``soft_box`` on a log scale: ``softness`` is a relative tolerance (0.2 = about 20 %).

    ``lo <= 0`` means no lower limit. Extents are scale quantities: 10 cm short of a 35 cm
    lower limit is a lot, 10 cm short of 1.3 m is not.
    """
    xs = np.maximum(x, 1e-6)
    d = np.log(hi) - np.log(xs)
    d = np.maximum(-d, 0.0)  # above hi
    if lo > 0:
        d = np.maximum(d, np.log(lo) - np.log(xs))
    return np.exp(-0.5 * (d / softness) ** 2)


def classify_segments(
    f: SegmentFeatures,
    priors: dict[str, SizePrior],
    *,
    softness: float,
    size_softness: float,
    rough_softness: float,
    min_points: float,
    background_weight: float,
    class_weights: tuple[float, float, float],
) -> np.ndarray:
    """(S, 4) float64 probabilities over OBJECTS for segments with features ``f``."""
    conf = f.count**2 / (f.count**2 + min_points**2)
    scores = np.empty((f.count.size, 3))
    for k, name in enumerate(OBJECTS.names[1:]):
        p = priors[name]
        scores[:, k] = (
            soft_box_relative(f.length, *p.length, size_softness)
            * soft_box_relative(f.width, *p.width, size_softness)
            * soft_box(f.top, *p.top, softness)
            * soft_box(f.bottom, *p.bottom, softness)
            * soft_box(f.rough, *p.rough, rough_softness)
            * conf
            * class_weights[k]
        )
    total = background_weight + scores.sum(axis=1, keepdims=True)
    out = np.empty((f.count.size, 4))
    out[:, 1:] = scores / total
    out[:, 0] = background_weight / total[:, 0]
    return out


@dataclass(frozen=True)
class SceneSegments:
    """What steps 1-3 give: per-point segment ids and roughness flags, and the ground map."""

    segment: np.ndarray  # (N,) int64 segment id, -1 for none (ground, outside the view, hidden)
    rough: np.ndarray  # (N,) int8: 1 rough, 0 smooth, -1 undefined
    ground: GroundMap  # the local ground-height map
    ground_pixels: np.ndarray  # (H, W) bool ground pixels of the range image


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
            kw = {k: (float(v[0]), float(v[1])) for k, v in val.items()}
            return SizePrior(**kw)
        except (TypeError, ValueError, IndexError, KeyError):
            pass
    raise _invalid(f"priors[{name!r}]", val, f"must map {', '.join(fields)} to [low, high] intervals")


_COUNTS = ("max_skip", "fragment_points", "fragment_window")
"""The options that are whole numbers (of pixels or points); every other number is a float."""

_SCORING = ("softness", "size_softness", "rough_softness", "min_points", "background_weight",
            "class_weights")
"""The options ``classify_segments`` takes (step 5)."""


class ProjectionSegmenter:
    """Ground removal + range-image segmentation + size classification; no weights, no state.

    Keyword options (all optional) are the parameters documented in the module docstring.
    """

    name = "projection"
    classes = OBJECTS

    def __init__(
        self,
        *,
        view: str = "full",
        ground_slope_deg: float = 10.0,
        ground_step_tol: float = 0.05,
        ground_height_tol: float = 0.25,
        ground_steep_tol: float = 0.1,
        ground_cell: float = 1.0,
        min_beta_deg: float = 10.0,
        max_gap: float = 1.0,
        max_skip: int = 2,
        fragment_points: int = 20,
        fragment_radius: float = 0.5,
        fragment_window: int = 2,
        occlusion_tol: float = 0.5,
        rough_tol: float = 0.05,
        softness: float = 0.15,
        size_softness: float = 0.2,
        rough_softness: float = 0.1,
        min_points: float = 10.0,
        background_weight: float = 0.4,
        class_weights: tuple[float, float, float] = (1.0, 0.8, 0.8),
        priors: dict[str, SizePrior] | None = None,
    ) -> None:
        from dtsbench.projection import VIEWS

        if view not in VIEWS:
            raise _invalid("view", view, f"must be one of {', '.join(VIEWS)}")
        positive = {
            "ground_cell": ground_cell,
            "ground_height_tol": ground_height_tol,
            "ground_steep_tol": ground_steep_tol,
            "max_gap": max_gap,
            "softness": softness,
            "size_softness": size_softness,
            "rough_softness": rough_softness,
            "rough_tol": rough_tol,
        }
        non_negative = {
            "ground_step_tol": ground_step_tol,
            "occlusion_tol": occlusion_tol,
            "min_points": min_points,
            "background_weight": background_weight,
            "max_skip": max_skip,
            "fragment_points": fragment_points,
            "fragment_radius": fragment_radius,
            "fragment_window": fragment_window,
        }
        for key, val in positive.items():
            if not (_is_number(val) and val > 0):
                raise _invalid(key, val, "must be a number > 0")
        for key, val in non_negative.items():
            if not (_is_number(val) and val >= 0):
                raise _invalid(key, val, "must be a number >= 0")
        angles = {"ground_slope_deg": ground_slope_deg, "min_beta_deg": min_beta_deg}
        for key, val in angles.items():
            if not (_is_number(val) and 0 < val < 90):
                raise _invalid(key, val, "must be an angle in (0, 90) degrees")
        self.view = VIEWS[view]
        for key, val in {**positive, **non_negative, **angles}.items():
            setattr(self, key, int(val) if key in _COUNTS else float(val))
        weights = list(class_weights) if isinstance(class_weights, (list, tuple)) else []
        if len(weights) != 3 or not all(_is_number(w) and w >= 0 for w in weights):
            raise _invalid("class_weights", class_weights, "must be three numbers >= 0 (car, ped., cyclist)")
        self.class_weights = tuple(float(w) for w in weights)
        given = dict(SIZE_PRIORS if priors is None else priors)
        missing = [c for c in OBJECTS.names[1:] if c not in given]
        if missing:
            raise _invalid("priors", sorted(given), f"lacks {', '.join(missing)}")
        self.priors = {name: _as_prior(name, val) for name, val in given.items()}

    stateless = True
    """Each scan's output depends on that scan alone: the evaluation may run scans at once."""

    def reset(self) -> None:
        """No state is kept between scans."""

    def segment(self, scan: Scan) -> SceneSegments:
        """Steps 1-3 of the module docstring."""
        from dtsbench.projection import project

        pts = scan.points
        proj = project(pts, self.view)
        xyz = np.ascontiguousarray(proj.image[..., :3])
        rng = np.ascontiguousarray(proj.image[..., 4])
        ground, gmap = label_ground(
            xyz,
            proj.mask,
            max_slope_deg=self.ground_slope_deg,
            step_tol=self.ground_step_tol,
            height_tol=self.ground_height_tol,
            steep_height_tol=self.ground_steep_tol,
            cell_size=self.ground_cell,
        )
        full_turn = self.view.full_turn
        seg = segment_range_image(
            xyz,
            rng,
            proj.mask & ~ground,
            ground,
            min_beta_deg=self.min_beta_deg,
            max_gap=self.max_gap,
            max_skip=self.max_skip,
            wrap=full_turn,
        )
        seg = absorb_fragments(
            xyz, seg, self.fragment_points, self.fragment_radius, self.fragment_window, full_turn
        )
        rough = surface_roughness(rng, seg, self.rough_tol)
        # Each point reads its pixel (one flat index per point; points outside the view read a
        # spare slot holding "no segment"). A point takes its pixel's segment only when it is
        # about as far as the pixel's owner: several points may share a pixel, and one far
        # behind the owner belongs to whatever it hit, not to the owner's segment.
        h, w = proj.mask.shape
        pix = np.where(proj.in_view, proj.rows.astype(np.int64) * w + proj.cols, h * w)
        seg_flat = np.append(seg.reshape(-1), -1)
        rng_flat = np.append(rng.reshape(-1), np.float32(np.nan))  # quiet NaN: never "near"
        rough_flat = np.append(rough.reshape(-1), np.int8(-1))
        r_pt = np.sqrt(np.einsum("ij,ij->i", pts[:, :3], pts[:, :3]))
        r_pix = rng_flat[pix]
        hidden = ~(np.abs(r_pt - r_pix) <= self.occlusion_tol + 0.02 * r_pix)
        seg_pt = seg_flat[pix]
        seg_pt[hidden] = -1
        return SceneSegments(segment=seg_pt, rough=rough_flat[pix], ground=gmap, ground_pixels=ground)

    def describe(self, scan: Scan, segments: SceneSegments) -> tuple[np.ndarray, np.ndarray, SegmentFeatures]:
        """(point indices in a segment, their segment number 0..S-1, features of the S segments)."""
        idx = np.flatnonzero(segments.segment >= 0)
        raw = segments.segment[idx]
        # Renumber the segments that have points 0..S-1 (a lookup table, no sort).
        present = np.bincount(raw) > 0 if raw.size else np.zeros(0, bool)
        lookup = np.cumsum(present) - 1
        seg = lookup[raw]
        num = int(present.sum())
        xyz = scan.points[idx, :3]
        ground_z = segments.ground.height_at(xyz[:, 0], xyz[:, 1])
        feats = segment_features(xyz, ground_z, segments.rough[idx], seg, num)
        return idx, seg, feats

    def classify(self, feats: SegmentFeatures) -> np.ndarray:
        """(S, 4) probabilities of segments with features ``feats`` (step 5)."""
        return classify_segments(feats, self.priors, **{key: getattr(self, key) for key in _SCORING})

    def predict(self, scan: Scan) -> np.ndarray:
        """(N, 4) float32 probabilities over background, car, pedestrian, cyclist."""
        n = scan.points.shape[0]
        out = np.zeros((n, 4), np.float32)
        out[:, 0] = 1.0
        if n == 0:
            return out
        idx, seg, feats = self.describe(scan, self.segment(scan))
        if idx.size == 0:
            return out
        probs = self.classify(feats).astype(np.float32)
        # Renormalise in float32 so each row sums to 1 to float precision.
        probs /= probs.sum(axis=1, keepdims=True)
        out[idx] = probs[seg]
        return out
