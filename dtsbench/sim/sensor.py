"""A Velodyne HDL-64E model: 64 beams, one revolution per scan, cast through open3d's Embree scene.

Beam elevations follow the real sensor's two laser blocks: the upper block's 32 lasers spread
evenly from +2.0 to -8.33 degrees (about 1/3 degree apart), the lower block's 32 from -8.83 to
-24.8 degrees (about 1/2 degree apart). Each laser has a small fixed azimuth offset, as the real
lasers do. 2,000 azimuth steps per revolution (0.18 degrees, the sensor at 10 Hz); the whole
revolution is cast from the pose at the scan's time stamp (no rolling-shutter skew).

Per return: Gaussian range noise (2 cm); a return is kept with probability falling with range,
with the incidence angle (grazing hits are lost) and with the surface's reflectivity, and lost
outright with the material's own drop-out probability (glass, tyres, foliage); intensity in
[0, 1] from the material's albedo and the incidence angle's cosine, with a little noise.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtsbench.sim.mesh import TriangleSoup

IGNORE_LABEL = 0xFFFF


def hdl64e_elevations() -> np.ndarray:
    """(64,) beam elevations in degrees, top to bottom."""
    upper = np.linspace(2.0, -8.33, 32)
    lower = np.linspace(-8.83, -24.8, 32)
    return np.concatenate([upper, lower])


@dataclass(frozen=True)
class SensorModel:
    azimuth_steps: int = 2000
    max_range: float = 120.0
    min_range: float = 2.0
    range_noise: float = 0.02
    base_dropout: float = 0.02
    seed_offsets: int = 7       # seed of the fixed per-laser azimuth offsets

    def directions(self) -> np.ndarray:
        """(64 * azimuth_steps, 3) unit ray directions in the sensor frame, beam-major (top beam
        first), each beam sweeping azimuth from +180 degrees (behind) down to -180 degrees."""
        el = np.deg2rad(hdl64e_elevations())
        offsets = np.random.default_rng(self.seed_offsets).uniform(-0.09, 0.09, 64)
        step = 2 * np.pi / self.azimuth_steps
        az = np.pi - step * (np.arange(self.azimuth_steps) + 0.5)
        A = az[None, :] + np.deg2rad(offsets)[:, None]
        E = np.broadcast_to(el[:, None], A.shape)
        d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1)
        return d.reshape(-1, 3)


@dataclass(frozen=True, eq=False)
class Sweep:
    """One simulated scan in the sensor frame: points (N, 4) float32, and per point the class id
    (OBJECTS) and instance id (track id + 1, 0 none); ``raw_instances`` holds the instance of
    every ray hit before drop-outs (for the occlusion level of the labels)."""

    points: np.ndarray
    classes: np.ndarray
    instances: np.ndarray
    raw_instances: np.ndarray


class Lidar:
    """Casts one revolution at a pose through a triangle soup."""

    def __init__(self, model: SensorModel | None = None):
        self.model = model or SensorModel()
        self._dirs = self.model.directions().astype(np.float64)

    def scan(self, soup: TriangleSoup, pose: np.ndarray, rng: np.random.Generator) -> Sweep:
        import open3d as o3d

        m = self.model
        R, t = pose[:3, :3], pose[:3, 3]
        dirs_w = self._dirs @ R.T
        # Cast in a frame centred on the sensor (world axes), so float32 keeps mm precision.
        verts = (soup.vertices.astype(np.float64) - t).astype(np.float32)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(soup.triangles))
        rays = np.concatenate([np.zeros_like(dirs_w), dirs_w], axis=1).astype(np.float32)
        hit = scene.cast_rays(o3d.core.Tensor(rays))
        rng_t = hit["t_hit"].numpy().astype(np.float64)
        prim = hit["primitive_ids"].numpy().astype(np.int64)
        normals = hit["primitive_normals"].numpy().astype(np.float64)
        ok = np.isfinite(rng_t) & (rng_t < m.max_range) & (rng_t > m.min_range)
        idx = np.flatnonzero(ok)
        r = rng_t[idx]
        tri = prim[idx]
        cos_inc = np.abs(np.einsum("ij,ij->i", normals[idx], dirs_w[idx]))
        albedo = soup.tri_albedo[tri]
        # Detection: returned energy ~ albedo * cos(incidence) / r^2 against a soft threshold,
        # times the material's and the sensor's own drop-out.
        energy = albedo * np.maximum(cos_inc, 1e-3) * (20.0 / np.maximum(r, 1.0)) ** 2
        p_keep = (1.0 - np.exp(-energy / 0.0015)) * (1.0 - soup.tri_dropout[tri]) * (1.0 - m.base_dropout)
        p_keep *= 1.0 - 0.25 * (r / m.max_range) ** 2
        raw_inst = soup.tri_instance[tri].astype(np.int64)
        keep = rng.random(len(idx)) < p_keep
        noise = rng.normal(0.0, m.range_noise, len(idx))
        intensity_noise = rng.normal(0.0, 0.03, len(idx))
        idx, r, tri, cos_inc, albedo = idx[keep], r[keep] + noise[keep], tri[keep], cos_inc[keep], albedo[keep]
        inten = np.clip(albedo * (0.35 + 0.65 * cos_inc) + intensity_noise[keep], 0.0, 1.0)
        xyz = self._dirs[idx] * r[:, None]
        pts = np.concatenate([xyz, inten[:, None]], axis=1).astype(np.float32)
        return Sweep(pts, soup.tri_class[tri].astype(np.int64), soup.tri_instance[tri].astype(np.int64), raw_inst)

    def rays_through(self, soup: TriangleSoup, pose: np.ndarray, ray_mask: np.ndarray,
                     instances: np.ndarray) -> dict[int, int]:
        """instance -> number of rays (of those in ``ray_mask``) that pass through it, with
        nothing else in the way counted: the hits it would get if it were not occluded."""
        import open3d as o3d

        sel = np.isin(soup.tri_instance, instances)
        if not sel.any():
            return {}
        tris = soup.triangles[sel]
        used, inverse = np.unique(tris.reshape(-1), return_inverse=True)
        verts = (soup.vertices[used].astype(np.float64) - pose[:3, 3]).astype(np.float32)
        tri_inst = soup.tri_instance[sel]
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(inverse.reshape(-1, 3).astype(np.uint32)))
        dirs_w = self._dirs[ray_mask] @ pose[:3, :3].T
        rays = np.concatenate([np.zeros_like(dirs_w), dirs_w], axis=1).astype(np.float32)
        lx = scene.list_intersections(o3d.core.Tensor(rays))
        ray_ids = lx["ray_ids"].numpy().astype(np.int64)
        t_hit = lx["t_hit"].numpy()
        inst = tri_inst[lx["primitive_ids"].numpy().astype(np.int64)]
        ok = (t_hit > self.model.min_range) & (t_hit < self.model.max_range)
        pairs = np.unique(ray_ids[ok] * (int(inst.max()) + 1) + inst[ok])
        counts = np.bincount(pairs % (int(inst.max()) + 1))
        return {int(i): int(counts[i]) for i in np.flatnonzero(counts)}
