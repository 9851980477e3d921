"""Range-image segmentation: connected components over neighbour pairs that pass the beta test.

Bogoslavskyi & Stachniss's criterion: for neighbouring returns at ranges d1 >= d2 whose rays are
alpha apart, ``beta = atan2(d2 sin(alpha), d1 - d2 cos(alpha))`` is large when both lie on one
surface and small when the far one is seen past the near one's edge. Neighbours are the next
object pixel to the right (wrapping round a 360-degree view) and below, past up to ``max_skip``
empty pixels but never across ground; alpha is measured between the actual rays.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


def _ahead(a: np.ndarray, k: int, axis: int, wrap: bool) -> np.ndarray:
    """``out[i] = a[i + k]`` along ``axis``: round the image with ``wrap``, else zero past its end."""
    if wrap:
        return np.roll(a, -k, axis=axis)
    n = a.shape[axis]
    src, dst = [slice(None), slice(None)], [slice(None), slice(None)]
    src[axis], dst[axis] = slice(k, n), slice(0, n - k)
    out = np.zeros_like(a)
    out[tuple(dst)] = a[tuple(src)]
    return out


def _pairs_along(obj: np.ndarray, blocked: np.ndarray, axis: int, max_skip: int,
                 wrap: bool) -> tuple[np.ndarray, np.ndarray]:
    """Flat pixel-index pairs (a, b): b is the next object pixel after a along ``axis``."""
    idx = np.arange(obj.size).reshape(obj.shape)
    firsts, seconds = [], []
    skippable = ~obj & ~blocked  # pixels the search may look past: empty and not ground
    between_ok = np.ones_like(obj)
    for k in range(1, max_skip + 2):
        if not wrap and k >= obj.shape[axis]:
            break
        take = obj & between_ok & _ahead(obj, k, axis, wrap)
        firsts.append(idx[take])
        seconds.append(_ahead(idx, k, axis, wrap)[take])
        # pixel a+k must be skippable for the search to continue to a+k+1
        between_ok = between_ok & _ahead(skippable, k, axis, wrap)
        if not between_ok.any():
            break
    return np.concatenate(firsts), np.concatenate(seconds)


def segment_range_image(xyz: np.ndarray, rng: np.ndarray, obj: np.ndarray, ground: np.ndarray, *,
                        min_beta_deg: float = 10.0, max_gap: float = 1.0, max_skip: int = 2,
                        wrap: bool = True) -> np.ndarray:
    """(H, W) int64 segment id per object pixel (0..S-1), -1 elsewhere, from per-pixel ``xyz``
    (H, W, 3) and ``rng``; ``obj`` the pixels to segment, ``ground`` those never crossed."""
    h, w = obj.shape
    labels = np.full((h, w), -1, np.int64)
    if not obj.any():
        return labels
    a_h, b_h = _pairs_along(obj, ground, axis=1, max_skip=max_skip, wrap=wrap)
    a_v, b_v = _pairs_along(obj, ground, axis=0, max_skip=max_skip, wrap=False)
    a, b = np.concatenate([a_h, a_v]), np.concatenate([b_h, b_v])
    p = np.ascontiguousarray(xyz, dtype=np.float32).reshape(-1, 3)
    r = np.ascontiguousarray(rng, dtype=np.float32).reshape(-1)
    pa, pb, ra, rb = p[a], p[b], r[a], r[b]
    cos_alpha = np.einsum("ij,ij->i", pa, pb) / np.maximum(ra * rb, np.float32(1e-12))
    np.clip(cos_alpha, -1.0, 1.0, out=cos_alpha)
    sin_alpha = np.sqrt(1.0 - cos_alpha * cos_alpha)
    d1, d2 = np.maximum(ra, rb), np.minimum(ra, rb)
    beta = np.arctan2(d2 * sin_alpha, d1 - d2 * cos_alpha)
    diff = pa - pb
    gap2 = np.einsum("ij,ij->i", diff, diff)
    keep = (beta > np.float32(np.radians(min_beta_deg))) & (gap2 < np.float32(max_gap * max_gap))
    a, b = a[keep], b[keep]
    nodes = np.flatnonzero(obj.reshape(-1))
    # only object pixels are graph nodes
    local = np.full(h * w, -1, np.int64)
    local[nodes] = np.arange(nodes.size)
    n = nodes.size
    graph = coo_matrix((np.ones(a.size, np.int8), (local[a], local[b])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    labels.reshape(-1)[nodes] = comp
    return labels


def absorb_fragments(xyz: np.ndarray, labels: np.ndarray, max_pixels: int, radius: float, window: int = 3,
                     wrap: bool = True) -> np.ndarray:
    """New (H, W) segment ids: each pixel of a segment under ``max_pixels`` pixels (a roof or top
    ring seen at a grazing angle) takes the segment of the nearest pixel (3-D) within ``window``
    rows and columns and ``radius`` metres that belongs to a segment of at least ``max_pixels``."""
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
    nr, nc = rs[:, None] + dr[None, :], cs[:, None] + dc[None, :]
    ok = (nr >= 0) & (nr < h)
    if wrap:
        nc %= w
    else:
        ok &= (nc >= 0) & (nc < w)
    nb = np.clip(nr, 0, h - 1) * w + np.clip(nc, 0, w - 1)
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
