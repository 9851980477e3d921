"""Triangle-mesh primitives in numpy (boxes, tapered boxes, cylinders, ellipsoids, tori) and their merging.

A ``Part`` is one piece of an object with one material: vertices (V, 3) float64 in the owner's frame,
triangles (T, 3) int64. A frame's parts, posed, merge into one ``TriangleSoup`` whose per-triangle
class, instance and material let the sensor label each ray hit exactly.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True)
class Material:
    """Surface response: ``albedo`` (near-infrared reflectivity, 0..1) and ``dropout`` (extra
    probability that a return is lost, e.g. glass or black rubber)."""

    albedo: float
    dropout: float = 0.0


@dataclass(frozen=True, eq=False)
class Part:
    vertices: np.ndarray
    triangles: np.ndarray
    material: Material

    def transformed(self, rot: np.ndarray, trans: np.ndarray) -> "Part":
        return Part(self.vertices @ rot.T + trans, self.triangles, self.material)


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(roll: float) -> np.ndarray:
    c, s = np.cos(roll), np.sin(roll)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


# Faces of a hexahedron whose corners are numbered bottom 0-3, top 4-7 (counter-clockwise seen
# from above, starting at -x -y): outward-facing triangles.
_HEX_TRIS = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7],     # bottom, top
                      [0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5],     # -y, +x sides
                      [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]],    # +y, -x sides
                     dtype=np.int64)


def hexahedron(bottom: np.ndarray, top: np.ndarray, material: Material) -> Part:
    """A six-faced solid from 4 bottom and 4 top corners (each (4, 3), ordered as ``_HEX_TRIS``)."""
    return Part(np.concatenate([np.asarray(bottom, float), np.asarray(top, float)], axis=0), _HEX_TRIS.copy(), material)


def box(size, center, material: Material) -> Part:
    """An axis-aligned box of ``size`` (sx, sy, sz) centred at ``center``."""
    sx, sy, sz = (float(s) / 2 for s in size)
    cx, cy, cz = (float(c) for c in center)
    rect = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]])
    bottom = np.column_stack([rect[:, 0] + cx, rect[:, 1] + cy, np.full(4, cz - sz)])
    top = np.column_stack([rect[:, 0] + cx, rect[:, 1] + cy, np.full(4, cz + sz)])
    return hexahedron(bottom, top, material)


def tapered_box(bottom_len: float, bottom_wid: float, top_len: float, top_wid: float, z0: float, z1: float,
                material: Material, x_top_shift: float = 0.0, x0: float = 0.0) -> Part:
    """A box whose top face is smaller (a car's cabin, a hood): bottom centred at x0, top at
    x0 + x_top_shift, spanning z0..z1."""
    def rect(length, width, cx, z):
        hl, hw = length / 2, width / 2
        return np.array([[cx - hl, -hw, z], [cx + hl, -hw, z], [cx + hl, hw, z], [cx - hl, hw, z]])

    return hexahedron(rect(bottom_len, bottom_wid, x0, z0), rect(top_len, top_wid, x0 + x_top_shift, z1), material)


@lru_cache(maxsize=None)
def _unit_cylinder(segments: int) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.column_stack([np.cos(a), np.sin(a)])
    v = np.concatenate([np.column_stack([ring, np.zeros(segments)]), np.column_stack([ring, np.ones(segments)]),
                        [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])
    i = np.arange(segments)
    j = (i + 1) % segments
    cb, ct = 2 * segments, 2 * segments + 1
    sides = np.concatenate([np.column_stack([i, j, j + segments]), np.column_stack([i, j + segments, i + segments])])
    caps = np.concatenate([np.column_stack([np.full(segments, cb), j, i]),
                           np.column_stack([np.full(segments, ct), i + segments, j + segments])])
    v.setflags(write=False)
    t = np.concatenate([sides, caps]).astype(np.int64)
    t.setflags(write=False)
    return v, t


def cylinder(radius: float, height: float, material: Material, segments: int = 12) -> Part:
    """A closed cylinder along +z from z=0 to z=height, centred on the z axis."""
    v, t = _unit_cylinder(segments)
    return Part(v * np.array([radius, radius, height]), t, material)


def segment_cylinder(p0, p1, radius: float, material: Material, segments: int = 8) -> Part:
    """A cylinder of ``radius`` from point p0 to point p1 (a limb, a bicycle tube)."""
    p0 = np.asarray(p0, float)
    d = np.asarray(p1, float) - p0
    length = max(float(np.sqrt(d @ d)), 1e-6)
    z = d / length
    # Any unit x perpendicular to z, then y = z cross x.
    if abs(z[0]) < 0.9:
        x = np.array([0.0, z[2], -z[1]])      # (1, 0, 0) x z
    else:
        x = np.array([-z[2], 0.0, z[0]])      # (0, 1, 0) x z
    x /= np.sqrt(x @ x)
    y = np.array([z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]])
    v, t = _unit_cylinder(segments)
    return Part(v @ np.column_stack([x * radius, y * radius, z * length]).T + p0, t, material)


def wheel(radius: float, width: float, center, material: Material, segments: int = 14) -> Part:
    """A disc wheel: a cylinder whose axis is the y axis, centred at ``center``."""
    c = cylinder(radius, width, material, segments)   # z axis -> y axis, centred on its width
    return c.transformed(rot_x(-np.pi / 2), np.asarray(center, float) - np.array([0.0, width / 2, 0.0]))


def ellipsoid(radii, center, material: Material, rings: int = 6, segments: int = 10) -> Part:
    """An ellipsoid (a tree crown, a bush, a head) of semi-axes ``radii`` at ``center``."""
    rx, ry, rz = (float(r) for r in radii)
    theta = np.linspace(0.0, np.pi, rings + 1)[1:-1]          # polar angles of the inner rings
    phi = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring_v = np.stack([rx * st * np.cos(phi), ry * st * np.sin(phi), rz * ct * np.ones_like(phi)], -1).reshape(-1, 3)
    v = np.concatenate([[[0, 0, rz]], ring_v, [[0, 0, -rz]]]) + np.asarray(center, float)
    n_r = rings - 1
    top, bot = 0, 1 + n_r * segments
    j = np.arange(segments)
    jn = (j + 1) % segments
    tris = [np.column_stack([np.full(segments, top), 1 + j, 1 + jn])]
    for r in range(n_r - 1):
        a = 1 + r * segments
        b = a + segments
        tris.append(np.column_stack([a + j, b + j, b + jn]))
        tris.append(np.column_stack([a + j, b + jn, a + jn]))
    last = 1 + (n_r - 1) * segments
    tris.append(np.column_stack([np.full(segments, bot), last + jn, last + j]))
    return Part(v, np.concatenate(tris).astype(np.int64), material)


def torus(major: float, minor: float, center, material: Material, segments: int = 16, tube: int = 5) -> Part:
    """A ring in the x-z plane (a bicycle tyre seen from the side), axis along y."""
    u = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    w = np.linspace(0.0, 2 * np.pi, tube, endpoint=False)
    U, W = np.meshgrid(u, w, indexing="ij")
    rr = major + minor * np.cos(W)
    v = np.stack([rr * np.cos(U), minor * np.sin(W), rr * np.sin(U)], -1).reshape(-1, 3)
    i = np.arange(segments)[:, None]
    k = np.arange(tube)[None, :]
    a = i * tube + k
    b = ((i + 1) % segments) * tube + k
    c = ((i + 1) % segments) * tube + (k + 1) % tube
    d = i * tube + (k + 1) % tube
    tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return Part(v + np.asarray(center, float), tris.astype(np.int64), material)


def quad(corners, material: Material) -> Part:
    """A flat quadrilateral (ground, a road marking) from 4 corners, facing +z when ccw from above."""
    return Part(np.asarray(corners, float), np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64), material)


@dataclass(frozen=True, eq=False)
class TriangleSoup:
    """Merged parts: vertices (V, 3) float32, triangles (T, 3) uint32, and per triangle the
    owner's class id, instance id (KITTI track id + 1, 0 = none), albedo and extra drop-out."""

    vertices: np.ndarray
    triangles: np.ndarray
    tri_class: np.ndarray
    tri_instance: np.ndarray
    tri_albedo: np.ndarray
    tri_dropout: np.ndarray


def apply(M: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``pts @ M[:3, :3].T + M[:3, 3]`` (M 3x3, 3x4 or 4x4) as element-wise products: no BLAS
    call, which on a busy machine costs more than the arithmetic for (N, 3) arrays."""
    p = np.asarray(pts, np.float64)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    t = M[:3, 3] if M.shape[1] > 3 else np.zeros(3)
    return np.stack([M[i, 0] * x + M[i, 1] * y + M[i, 2] * z + t[i] for i in range(3)], axis=1)


def merge(groups: list[tuple[list[Part], int, int]]) -> TriangleSoup:
    """Merge (parts, class id, instance id) groups into one soup."""
    parts = [p for ps, _, _ in groups for p in ps]
    n_tri = np.array([len(p.triangles) for p in parts], dtype=np.int64)
    n_vert = np.array([len(p.vertices) for p in parts], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(n_vert)[:-1]])
    tris = np.concatenate([p.triangles for p in parts]) + np.repeat(offsets, n_tri)[:, None]
    per_part_class = np.array([c for ps, c, _ in groups for _ in ps], dtype=np.int64)
    per_part_inst = np.array([i for ps, _, i in groups for _ in ps], dtype=np.int64)
    albedo = np.array([p.material.albedo for p in parts], dtype=np.float64)
    dropout = np.array([p.material.dropout for p in parts], dtype=np.float64)
    return TriangleSoup(np.concatenate([p.vertices for p in parts]).astype(np.float32), tris.astype(np.uint32),
                        *(np.repeat(a, n_tri) for a in (per_part_class, per_part_inst, albedo, dropout)))
