"""Range-image segmentation: connected components over neighbour pairs that pass the beta test.

(``absorb_fragments`` then joins the small fragments these leave to a larger neighbour.)

Bogoslavskyi & Stachniss's criterion: for two neighbouring returns at ranges d1 >= d2 whose
rays are an angle alpha apart, the angle

    beta = atan2(d2 sin(alpha), d1 - d2 cos(alpha))

is large when both lie on one surface and small when the far one is seen past the edge of the
near one. A pair is joined when beta exceeds ``min_beta_deg`` and the points are less than
``max_gap`` metres apart (a cap that keeps far, sparse returns from chaining together).

Neighbours are the next object pixel to the right (the image wraps around in azimuth when the
view covers 360 degrees) and the next one below, looking past up to ``max_skip`` empty pixels
(lasers that returned nothing, rows the projection leaves empty) but never across a pixel that
belongs to the ground. alpha is measured between the two actual rays, so it holds for any
view. The components come from ``scipy.sparse.csgraph.connected_components``; the loop is over
the few skip distances, never over pixels.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


def _pairs_along(
    obj: np.ndarray, blocked: np.ndarray, axis: int, max_skip: int, wrap: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Flat pixel-index pairs (a, b): b is the next object pixel after a along ``axis``."""
    h, w = obj.shape
    idx = np.arange(h * w).reshape(h, w)
    firsts, seconds = [], []
    # Pixels the search may look past: empty and not ground.
    skippable = ~obj & ~blocked
    between_ok = np.ones_like(obj)
    for k in range(1, max_skip + 2):
        if wrap:
            nb_obj = np.roll(obj, -k, axis=axis)
            nb_idx = np.roll(idx, -k, axis=axis)
        else:
            n = obj.shape[axis]
            if k >= n:
                break
            sl_a = [slice(None), slice(None)]
            sl_b = [slice(None), slice(None)]
            sl_a[axis] = slice(0, n - k)
            sl_b[axis] = slice(k, n)
            nb_obj = np.zeros_like(obj)
            nb_obj[tuple(sl_a)] = obj[tuple(sl_b)]
            nb_idx = np.zeros_like(idx)
            nb_idx[tuple(sl_a)] = idx[tuple(sl_b)]
        take = obj & between_ok & nb_obj
        firsts.append(idx[take])
        seconds.append(nb_idx[take])
        # Pixel a+k must be skippable for the search to continue to a+k+1.
        if wrap:
            step_ok = np.roll(skippable, -k, axis=axis)
        else:
            step_ok = np.zeros_like(obj)
            step_ok[tuple(sl_a)] = skippable[tuple(sl_b)]
        between_ok = between_ok & step_ok
        if not between_ok.any():
            break
    return np.concatenate(firsts), np.concatenate(seconds)


def segment_range_image(
    xyz: np.ndarray,
    rng: np.ndarray,
    obj: np.ndarray,
    ground: np.ndarray,
    *,
    min_beta_deg: float = 10.0,
    max_gap: float = 1.0,
    max_skip: int = 2,
    wrap: bool = True,
) -> np.ndarray:
    """(H, W) int64 segment id per object pixel (0..S-1), -1 elsewhere.

    ``xyz`` (H, W, 3) and ``rng`` (H, W) per-pixel coordinates and range; ``obj`` (H, W) the
    pixels to segment (valid, not ground); ``ground`` (H, W) pixels the search may not cross.
    """
    h, w = obj.shape
    labels = np.full((h, w), -1, np.int64)
    if not obj.any():
        return labels
    a_h, b_h = _pairs_along(obj, ground, axis=1, max_skip=max_skip, wrap=wrap)
    a_v, b_v = _pairs_along(obj, ground, axis=0, max_skip=max_skip, wrap=False)
    a = np.concatenate([a_h, a_v])
    b = np.concatenate([b_h, b_v])
    p = np.ascontiguousarray(xyz, dtype=np.float32).reshape(-1, 3)
    r = np.ascontiguousarray(rng, dtype=np.float32).reshape(-1)
    pa, pb = p[a], p[b]
    ra, rb = r[a], r[b]
    # alpha from the two rays; beta from the law of sines (see the module docstring).
    cos_alpha = np.einsum("ij,ij->i", pa, pb) / np.maximum(ra * rb, np.float32(1e-12))
    np.clip(cos_alpha, -1.0, 1.0, out=cos_alpha)
    sin_alpha = np.sqrt(1.0 - cos_alpha * cos_alpha)
    d1 = np.maximum(ra, rb)
    d2 = np.minimum(ra, rb)
    beta = np.arctan2(d2 * sin_alpha, d1 - d2 * cos_alpha)
    diff = pa - pb
    gap2 = np.einsum("ij,ij->i", diff, diff)
    keep = (beta > np.float32(np.radians(min_beta_deg))) & (gap2 < np.float32(max_gap * max_gap))
    a, b = a[keep], b[keep]
    nodes = np.flatnonzero(obj.reshape(-1))
    # Compact node numbering: only object pixels are graph nodes.
    local = np.full(h * w, -1, np.int64)
    local[nodes] = np.arange(nodes.size)
    n = nodes.size
    graph = coo_matrix((np.ones(a.size, np.int8), (local[a], local[b])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    labels.reshape(-1)[nodes] = comp
    return labels


def absorb_fragments(
    xyz: np.ndarray, labels: np.ndarray, max_pixels: int, radius: float, window: int = 3, wrap: bool = True
) -> np.ndarray:
    """Pixels of small segments join the nearest larger segment close by in image and space.

    A roof seen at a grazing angle, or the top ring across a car, breaks off in fragments of a
    few returns that the beta test cannot join (the rings lie metres apart there). Every pixel
    of a segment with fewer than ``max_pixels`` pixels looks at the pixels up to ``window`` rows
    and columns away and takes the segment of the nearest one (3-D distance) that belongs to a
    segment with at least ``max_pixels`` pixels, if it lies within ``radius`` metres.
    The work is over (small pixels x window offsets), not over the image.
    ``labels`` (H, W) segment ids, -1 for none; returns the new (H, W) ids.
    """
    out = labels.copy()
    h, w = labels.shape
    inseg = labels >= 0
    if max_pixels <= 1 or window < 1 or not inseg.any():
        return out
    counts = np.bincount(labels[inseg])
    size = np.zeros(labels.shape, np.int64)
    size[inseg] = counts[labels[inseg]]
    big = inseg & (size >= max_pixels)
    rs, cs = np.nonzero(inseg & ~big)
    if rs.size == 0 or not big.any():
        return out
    offs = np.arange(-window, window + 1)
    dr, dc = np.meshgrid(offs, offs, indexing="ij")
    keep = (dr != 0) | (dc != 0)
    dr, dc = dr[keep], dc[keep]
    nr = rs[:, None] + dr[None, :]
    nc = cs[:, None] + dc[None, :]
    ok = (nr >= 0) & (nr < h)
    if wrap:
        nc %= w
    else:
        ok &= (nc >= 0) & (nc < w)
    nr = np.clip(nr, 0, h - 1)
    nc = np.clip(nc, 0, w - 1)
    nb = nr * w + nc
    ok &= big.reshape(-1)[nb]
    p = np.ascontiguousarray(xyz, dtype=np.float32).reshape(-1, 3)
    diff = p[nb] - p[rs * w + cs][:, None, :]
    d2 = np.einsum("ijk,ijk->ij", diff, diff)
    d2[~ok] = np.inf
    best = np.argmin(d2, axis=1)
    rows = np.arange(rs.size)
    found = d2[rows, best] < radius * radius
    out[rs[found], cs[found]] = labels.reshape(-1)[nb[rows, best]][found]
    return out
