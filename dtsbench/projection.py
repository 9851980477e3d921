"""Points <-> range image: spherical projection with each point's pixel kept for the way back.

A ``View`` is an image size and a field of view; rows come from the pitch, columns from the yaw
(the RangeNet++ convention), floored::

    col = (0.5 - atan2(y, x) / hfov) * W       row = (fov_up - asin(z / r)) / (fov_up - fov_down) * H

Column 0 is the view's left edge, row 0 its top; the full view (hfov 360 deg) wraps. A point outside
the view (or whose range is not finite and > 0) gets ``in_view`` False and row/col -1, never clamped.
The nearest point owns a pixel (equal ranges: the lowest index).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["View", "VIEWS", "Projection", "project", "pixel_coordinates", "get_view"]


@dataclass(frozen=True)
class View:
    """Image size and field of view of a range image.

    height, width   pixels
    fov_up_deg      pitch of the top edge (degrees, positive up)
    fov_down_deg    pitch of the bottom edge (degrees, negative below the horizon)
    hfov_deg        horizontal extent in degrees, centred on the sensor's +x axis (360 = full turn)
    """

    height: int
    width: int
    fov_up_deg: float = 3.0
    fov_down_deg: float = -25.0
    hfov_deg: float = 360.0
    name: str = ""

    def __post_init__(self) -> None:
        if self.height <= 0 or self.width <= 0:
            raise ValueError(f"View size must be positive, got {self.height}x{self.width}")
        if not self.fov_up_deg > self.fov_down_deg:
            raise ValueError("View.fov_up_deg must be above fov_down_deg")
        if not 0.0 < self.hfov_deg <= 360.0:
            raise ValueError(f"View.hfov_deg must be in (0, 360], got {self.hfov_deg}")

    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width)

    @property
    def full_turn(self) -> bool:
        return self.hfov_deg >= 360.0


VIEWS: dict[str, View] = {
    "squeezeseg": View(64, 512, 3.0, -25.0, 90.0, "squeezeseg"),
    "kitti-tracking": View(64, 324, 3.0, -25.0, 90.0, "kitti-tracking"),
    "full": View(64, 2048, 3.0, -25.0, 360.0, "full"),
}
"""The paper's views: the SqueezeSeg front view (64x512, front 90 deg), the KITTI-tracking front
view (64x324, front 90 deg) and the RangeNet++ full turn (64x2048)."""


def get_view(view: "str | View") -> View:
    """A View, or the one named in ``VIEWS``."""
    if not isinstance(view, View) and view not in VIEWS:
        raise ValueError(f"unknown view {view!r}; known: {', '.join(VIEWS)}")
    return VIEWS.get(view, view)


@dataclass(frozen=True, eq=False)
class Projection:
    """A projected scan: the image, and for every point the pixel it fell on.

    image    (H, W, 5) float32: x, y, z, intensity, range of the owning point (0 where empty)
    mask     (H, W) bool: pixel has an owner; owner (H, W) int64: its index (the nearest), else -1
    rows, cols, in_view  (N,) int32, int32, bool: each point's pixel, -1 / False outside the view
    """

    view: View
    image: np.ndarray
    mask: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    in_view: np.ndarray
    owner: np.ndarray

    @property
    def num_points(self) -> int:
        return int(self.rows.shape[0])

    def gather(self, per_pixel: np.ndarray, fill=0) -> np.ndarray:
        """Per-pixel values (H, W, ...) -> per-point values (N, ...); ``fill`` outside the view."""
        per_pixel = np.asarray(per_pixel)
        if per_pixel.shape[:2] != self.mask.shape:
            raise ValueError(f"gather: expected an array of shape {self.mask.shape} + (...), got {per_pixel.shape}")
        out = np.full((self.num_points,) + per_pixel.shape[2:], fill, dtype=per_pixel.dtype)
        inside = self.in_view
        out[inside] = per_pixel[self.rows[inside], self.cols[inside]]
        return out

    def scatter(self, per_point: np.ndarray, fill=0) -> np.ndarray:
        """Per-point values (N, ...) -> per-pixel values (H, W, ...) of the owners; ``fill`` where empty."""
        per_point = np.asarray(per_point)
        if per_point.shape[0] != self.num_points:
            raise ValueError(f"scatter: expected {self.num_points} values, got {per_point.shape[0]}")
        out = np.full(self.mask.shape + per_point.shape[1:], fill, dtype=per_point.dtype)
        out[self.mask] = per_point[self.owner[self.mask]]
        return out


def _pixels(xyz: np.ndarray, view: View) -> tuple:
    """(cand, rows, cols, rng, ok) in float32: ``cand`` the candidate points' indices (None: all; a
    front view keeps those with x > 0, |y| < x tan(hfov/2 + 1 deg)), and per candidate its row,
    column (garbage where not in view), range and whether it is in view."""
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    cand = None
    with np.errstate(invalid="ignore", over="ignore"):
        if view.hfov_deg <= 180.0:
            slack = np.tan(np.radians(min(view.hfov_deg / 2 + 1.0, 90.0)))
            cand = np.flatnonzero((x > 0) & (np.abs(y) <= x * np.float32(slack)))
            x, y, z = x[cand], y[cand], z[cand]
        rng = np.sqrt(x * x + y * y + z * z)
    up, down = np.radians(view.fov_up_deg), np.radians(view.fov_down_deg)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.arctan2(y, x)
        u *= np.float32(-view.width / np.radians(view.hfov_deg))
        u += np.float32(0.5 * view.width)
        v = np.arcsin(z / rng)
        v -= np.float32(up)
        v *= np.float32(-view.height / (up - down))
        ok = (rng > 0) & (rng < np.inf) & (v >= 0) & (v < view.height) & (u >= 0)  # False for NaN
        if not view.full_turn:
            ok &= u < view.width
    with np.errstate(invalid="ignore"):
        rows = v.astype(np.int32)  # non-negative where in view, so truncation is the floor
        cols = u.astype(np.int32)
    if view.full_turn:
        cols[cols >= view.width] -= view.width  # yaw = -180 deg (u == W) is column 0's direction
    return cand, rows, cols, rng, ok


def _full_arrays(n: int, cand, rows, cols, ok) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, in_view) for all n points, -1 / False outside the view."""
    if cand is None:
        out = ~ok
        rows[out] = cols[out] = -1
        return rows, cols, ok
    sel = cand[ok]
    all_rows, all_cols, in_view = np.full(n, -1, np.int32), np.full(n, -1, np.int32), np.zeros(n, bool)
    all_rows[sel], all_cols[sel], in_view[sel] = rows[ok], cols[ok], True
    return all_rows, all_cols, in_view


def pixel_coordinates(xyz: np.ndarray, view: View) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, in_view) of points (N, >=3) without choosing owners; -1 / False outside the view."""
    xyz = np.asarray(xyz)
    cand, rows, cols, _, ok = _pixels(xyz, get_view(view))
    return _full_arrays(xyz.shape[0], cand, rows, cols, ok)


def project(points: np.ndarray, view: "str | View" = "full") -> Projection:
    """Project points (N, 3) or (N, >=4: x, y, z, intensity, ...) into a range image of ``view``."""
    view = get_view(view)
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"project: points must be (N, 3) or (N, 4), got {points.shape}")
    if points.shape[0] >= 2**31:
        raise ValueError("project: at most 2**31 - 1 points")
    h, w = view.height, view.width
    n, size = points.shape[0], h * w
    cand, r, c, rng, ok = _pixels(points, view)
    # Nearest wins, lowest index among equal ranges: one min-reduction per pixel over the key
    # (float32 bits of the range << 32 | candidate position); non-negative float32 bit patterns
    # sort as the values do. Candidates outside the view go to a spare bin past the image. ufunc.at is
    # unbuffered, so repeated pixels are resolved exactly.
    flat = r.astype(np.int64)
    flat *= w
    flat += c
    flat[~ok] = size
    key = rng.astype(np.float32, copy=False).view(np.int32).astype(np.int64)
    key <<= 32
    key |= np.arange(key.shape[0], dtype=np.int64)  # candidate position: ordered as point index
    empty = np.iinfo(np.int64).max
    best = np.full(size + 1, empty, dtype=np.int64)
    np.minimum.at(best, flat, key)
    best = best[:size]
    mask = best != empty
    pix = np.flatnonzero(mask)
    won = best[pix] & 0xFFFFFFFF  # candidate positions of the owners
    owners = won if cand is None else cand[won]
    owner = np.full(size, -1, dtype=np.int64)
    owner[pix] = owners
    rows, cols, in_view = _full_arrays(n, cand, r, c, ok)
    # Channel-first storage: image.transpose(2, 0, 1) is the contiguous (5, H, W) a network takes.
    planes = np.zeros((5, size), dtype=np.float32)
    gathered = points.take(owners, axis=0)[:, :4]
    planes[:gathered.shape[1], pix] = gathered.T
    planes[4, pix] = rng[won]
    return Projection(view=view, image=planes.reshape(5, h, w).transpose(1, 2, 0), mask=mask.reshape(h, w),
                      rows=rows, cols=cols, in_view=in_view, owner=owner.reshape(h, w))
