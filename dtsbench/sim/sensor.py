"""A Velodyne HDL-64E model: 64 beams, one revolution per scan, cast through open3d's Embree scene.

The sensor model (beams, noise, drop-outs, intensity) is described in docs/simulator.md. A return
is kept with a probability that falls with the returned energy (albedo, incidence, 1/r^2), times
the material's and the sensor's drop-out and a soft cut-off near 80 m.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtsbench.sim.hdl64e import ELEVATIONS_DEG, HEIGHTS_M, reflectance
from dtsbench.sim.mesh import TriangleSoup, apply

IGNORE_LABEL = 0xFFFF


def hdl64e_elevations() -> np.ndarray:
    """(64,) beam elevations in degrees, top to bottom: the two laser blocks, evenly spread."""
    return np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.83, -24.8, 32)])


@dataclass(frozen=True)
class SensorModel:
    azimuth_steps: int = 2000
    max_range: float = 120.0
    min_range: float = 2.0
    range_noise: float = 0.02
    base_dropout: float = 0.02
    detect_energy: float = 0.015  # returned energy at which a hit is kept with probability 1 - 1/e
    soft_range: float = 78.0      # where the range cut-off halves the detection probability
    rolling_shutter: bool = False   # each column fired at its own time (the caller gives the column poses)
    laser_range_bias: float = 0.0   # per-laser range offsets (m, standard deviation), fixed per sensor
    laser_gain_spread: float = 0.0  # per-laser intensity gains (relative spread)
    seed_offsets: int = 7       # seed of the fixed per-laser azimuth offsets
    # KITTI's lasers as measured (``dtsbench.sim.hdl64e``), its reflectance scale, and every hit recomputed
    # in float64 (``exact_hits``: Embree's AVX2 / AVX-512 last bits do not reach the files)
    measured_lasers: bool = False
    kitti_reflectance: bool = False
    exact_hits: bool = False

    def elevations(self) -> np.ndarray:
        """(64,) beam elevations in degrees, top to bottom."""
        return np.asarray(ELEVATIONS_DEG, np.float64) if self.measured_lasers else hdl64e_elevations()

    def origins(self) -> np.ndarray:
        """(64, 3) origin of each laser in the sensor frame (all zero unless measured_lasers)."""
        o = np.zeros((64, 3))
        if self.measured_lasers:
            o[:, 2] = HEIGHTS_M
        return o

    def directions(self) -> np.ndarray:
        """(64 * azimuth_steps, 3) unit ray directions in the sensor frame, beam-major (top beam
        first), each beam sweeping azimuth from +180 degrees (behind) down to -180 degrees."""
        el = np.deg2rad(self.elevations())
        offsets = np.random.default_rng(self.seed_offsets).uniform(-0.09, 0.09, 64)
        step = 2 * np.pi / self.azimuth_steps
        az = np.pi - step * (np.arange(self.azimuth_steps) + 0.5)
        A = az[None, :] + np.deg2rad(offsets)[:, None]
        E = np.broadcast_to(el[:, None], A.shape)
        return np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)

    def laser_constants(self) -> tuple[np.ndarray, np.ndarray]:
        """(64,) range offsets (m) and (64,) intensity gains of the lasers."""
        g = np.random.default_rng(self.seed_offsets + 1)
        bias = g.normal(0.0, 1.0, 64) * self.laser_range_bias
        return bias, 1.0 + g.uniform(-1.0, 1.0, 64) * self.laser_gain_spread

    def column_times(self) -> np.ndarray:
        """(azimuth_steps,) firing time of each column relative to the scan's time stamp (s):
        the head turns clockwise once per 0.1 s and passes straight ahead (+x) at the stamp."""
        W = self.azimuth_steps
        return ((np.arange(W) + 0.5) / W - 0.5) * 0.1


def rigid_inverse(pose: np.ndarray) -> np.ndarray:
    """The inverse of a rigid 4x4 transform, [R^T, -R^T t], by element-wise products (no LAPACK)."""
    R, t = pose[:3, :3], pose[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -(R[0] * t[0] + R[1] * t[1] + R[2] * t[2])
    return out


def exact_hits(verts: np.ndarray, triangles: np.ndarray, prim: np.ndarray, origins: np.ndarray,
               dirs: np.ndarray, t_hit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances (float64, inf where Embree found nothing) and unit normals of the hits, recomputed
    from the hit triangles' float32 vertices with Moller-Trumbore in IEEE-exact float64 (no fused or
    reordered sums): they depend on which triangle was hit, not on the CPU's vector width."""
    n_rays = len(t_hit)
    t = np.full(n_rays, np.inf)
    normals = np.zeros((n_rays, 3))
    idx = np.flatnonzero(np.isfinite(t_hit))
    tri = np.asarray(triangles)[prim[idx].astype(np.int64)]
    v = np.asarray(verts, np.float64)
    v0, v1, v2 = v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]]
    e1, e2 = v1 - v0, v2 - v0
    o = np.asarray(origins, np.float64)[idx]
    d = np.asarray(dirs, np.float64)[idx]
    p = np.cross(d, e2)
    det = (e1 * p).sum(axis=1)
    q = np.cross(o - v0, e1)
    with np.errstate(divide="ignore", invalid="ignore"):
        tt = (e2 * q).sum(axis=1) / det
        nrm = np.cross(e1, e2)
        nrm /= np.sqrt((nrm * nrm).sum(axis=1))[:, None]
    # a degenerate triangle: keep the ray's hit out rather than invent a distance
    good = np.isfinite(tt) & np.isfinite(nrm).all(axis=1)
    t[idx[good]] = tt[good]
    normals[idx[good]] = nrm[good]
    return t, normals


@dataclass(frozen=True, eq=False)
class Sweep:
    """One scan in the sensor frame: points (N, 4) float32, per point the class (OBJECTS) and instance
    (track id + 1, 0 none); ``raw_instances``: every ray hit's before drop-outs (for occlusion levels)."""

    points: np.ndarray
    classes: np.ndarray
    instances: np.ndarray
    raw_instances: np.ndarray


class Lidar:
    """Casts one revolution at a pose through a triangle soup."""

    def __init__(self, model: SensorModel | None = None):
        self.model = model or SensorModel()
        self._dirs = self.model.directions().astype(np.float64)
        self._origins = np.repeat(self.model.origins(), self.model.azimuth_steps, axis=0)   # beam-major
        self._rays = None   # the open3d tensor of the rays, made on first use

    def scan(self, soup: TriangleSoup, pose: np.ndarray, rng: np.random.Generator,
             column_poses: np.ndarray | None = None) -> Sweep:
        """One revolution from ``pose`` (sensor-to-world at the scan's time stamp). With
        ``column_poses`` ((azimuth_steps, 4, 4), rolling shutter) each column is cast from its
        own pose and its points are given in the sensor frame of that instant, as a real
        Velodyne's raw points are."""
        import open3d as o3d

        m = self.model
        # Cast in the sensor frame: the scene's vertices move, the rays stay fixed.
        inv = rigid_inverse(pose) if m.exact_hits else np.linalg.inv(pose)
        verts = apply(inv, soup.vertices).astype(np.float32)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(soup.triangles))
        if column_poses is not None:
            cp = np.asarray(column_poses, float)
            if m.exact_hits:   # the same product as element-wise sums in a fixed order (no BLAS)
                rel = sum(inv[None, :, k, None] * cp[:, None, k, :] for k in range(4))
            else:
                rel = inv[None] @ cp   # column -> scan frame
            col = np.arange(len(self._dirs)) % m.azimuth_steps
            R, o = rel[col, :3, :3], rel[col, :3, 3]
            d, lo = self._dirs, self._origins
            dirs = np.stack([R[:, i, 0] * d[:, 0] + R[:, i, 1] * d[:, 1] + R[:, i, 2] * d[:, 2] for i in range(3)], 1)
            if m.measured_lasers:
                o = o + np.stack([R[:, i, 0] * lo[:, 0] + R[:, i, 1] * lo[:, 1] + R[:, i, 2] * lo[:, 2]
                                  for i in range(3)], 1)
            hit = scene.cast_rays(o3d.core.Tensor(np.concatenate([o, dirs], 1).astype(np.float32)))
            cast_dirs, cast_origins = dirs, o
        else:
            if self._rays is None:
                self._rays = o3d.core.Tensor(np.concatenate([self._origins, self._dirs], axis=1).astype(np.float32))
            hit = scene.cast_rays(self._rays)
            cast_dirs, cast_origins = self._dirs, self._origins
        rng_t = hit["t_hit"].numpy()
        if m.exact_hits:
            rng_t, normals = exact_hits(verts, soup.triangles, hit["primitive_ids"].numpy(),
                                        cast_origins, cast_dirs, rng_t)
        idx = np.flatnonzero(np.isfinite(rng_t) & (rng_t < m.max_range) & (rng_t > m.min_range))
        r = rng_t[idx].astype(np.float64)
        tri = hit["primitive_ids"].numpy()[idx].astype(np.int64)
        n = normals[idx] if m.exact_hits else hit["primitive_normals"].numpy()[idx]
        d = cast_dirs[idx]
        cos_inc = np.abs(n[:, 0] * d[:, 0] + n[:, 1] * d[:, 1] + n[:, 2] * d[:, 2])
        albedo = soup.tri_albedo[tri]
        energy = albedo * (0.3 + 0.7 * cos_inc) * (20.0 / np.maximum(r, 1.0)) ** 2
        p_keep = (1.0 - np.exp(-energy / m.detect_energy)) * (1.0 - soup.tri_dropout[tri]) * (1.0 - m.base_dropout)
        p_keep /= 1.0 + np.exp((r - m.soft_range) / 4.0)
        raw_inst = soup.tri_instance[tri]
        keep = rng.random(len(idx)) < p_keep
        noise = rng.normal(0.0, m.range_noise, len(idx))
        intensity_noise = rng.normal(0.0, 0.03, len(idx))
        idx, r, tri, cos_inc, albedo = idx[keep], r[keep] + noise[keep], tri[keep], cos_inc[keep], albedo[keep]
        inten = albedo * (0.7 + 0.3 * cos_inc) + intensity_noise[keep]
        if m.laser_range_bias or m.laser_gain_spread:
            bias, gain = m.laser_constants()
            beam = idx // m.azimuth_steps
            r = r + bias[beam]
            inten = inten * gain[beam]
        inten = np.clip(inten, 0.0, 1.0)
        if m.kitti_reflectance:
            inten = np.round(reflectance(inten), 2)   # KITTI's steps of 0.01
        pts = np.empty((len(idx), 4), np.float32)
        xyz = self._dirs[idx] * r[:, None]
        if m.measured_lasers:
            xyz += self._origins[idx]
        # exact_hits: on a 0.1 mm grid, so that last-bit differences upstream do not reach the file
        pts[:, :3] = np.round(xyz, 4) if m.exact_hits else xyz
        pts[:, 3] = inten
        return Sweep(pts, soup.tri_class[tri], soup.tri_instance[tri], raw_inst)

    def rays_through(self, soup: TriangleSoup, pose: np.ndarray, boxes: dict[int, np.ndarray]) -> dict[int, int]:
        """instance -> how many rays pass through it (nothing else in the way counted): the hits
        it would get unoccluded. ``boxes`` maps instance -> (8, 3) box corners in the sensor
        frame; only the rays within each box's angular extent are cast."""
        import open3d as o3d

        if not boxes:
            return {}
        m = self.model
        W = m.azimuth_steps
        step = 2 * np.pi / W
        el = np.deg2rad(m.elevations())
        rows_cols = []
        for c in boxes.values():
            az = np.arctan2(c[:, 1], c[:, 0])
            if az.max() - az.min() > np.pi:          # straddles the back (+-180 deg): skip, not in the camera
                continue
            elv = np.arctan2(c[:, 2], np.hypot(c[:, 0], c[:, 1]))
            c0 = int(np.floor((np.pi - az.max()) / step)) - 2
            c1 = int(np.ceil((np.pi - az.min()) / step)) + 2
            beams = np.flatnonzero((el >= elv.min() - 0.01) & (el <= elv.max() + 0.01))
            cols = np.arange(max(c0, 0), min(c1, W))
            rows_cols.append((beams[:, None] * W + cols[None, :]).reshape(-1))
        if not rows_cols:
            return {}
        ray_idx = np.unique(np.concatenate(rows_cols))
        sel = np.isin(soup.tri_instance, np.fromiter(boxes.keys(), dtype=np.int64))
        if not sel.any():
            return {}
        used, inverse = np.unique(soup.triangles[sel].reshape(-1), return_inverse=True)
        verts = apply(np.linalg.inv(pose), soup.vertices[used]).astype(np.float32)
        tri_inst = soup.tri_instance[sel]
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(inverse.reshape(-1, 3).astype(np.uint32)))
        d = self._dirs[ray_idx]
        rays = np.concatenate([np.zeros_like(d), d], axis=1).astype(np.float32)
        lx = scene.list_intersections(o3d.core.Tensor(rays))
        ray_ids = lx["ray_ids"].numpy().astype(np.int64)
        t_hit = lx["t_hit"].numpy()
        inst = tri_inst[lx["primitive_ids"].numpy().astype(np.int64)]
        ok = (t_hit > m.min_range) & (t_hit < m.max_range)
        if not ok.any():
            return {}
        base = int(inst.max()) + 1
        counts = np.bincount(np.unique(ray_ids[ok] * base + inst[ok]) % base)
        return {int(i): int(counts[i]) for i in np.flatnonzero(counts)}
