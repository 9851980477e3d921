"""A Velodyne HDL-64E model: 64 beams, one revolution per scan, cast through open3d's Embree scene.

Beam elevations follow the real sensor's two laser blocks: the upper block's 32 lasers spread
evenly from +2.0 to -8.33 degrees (about 1/3 degree apart), the lower block's 32 from -8.83 to
-24.8 degrees (about 1/2 degree apart). Each laser has a small fixed azimuth offset, as the real
lasers do. 2,000 azimuth steps per revolution (0.18 degrees, the sensor at 10 Hz); the whole
revolution is cast from the pose at the scan's time stamp (no rolling-shutter skew).

Per return: Gaussian range noise (2 cm); a return is kept with a probability that falls with
the returned energy (albedo, incidence angle, 1/r^2: dark, distant and grazing hits are lost),
with the material's own drop-out probability (glass, tyres, foliage) and a soft cut-off near
80 m (KITTI's files hold nothing beyond 80 m; the hard limit is 120 m); intensity in [0, 1]
from the material's albedo and the incidence angle's cosine, with a little noise.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtsbench.sim.mesh import TriangleSoup, apply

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
    detect_energy: float = 0.015  # returned energy at which a hit is kept with probability 1 - 1/e
    soft_range: float = 78.0      # where the range cut-off halves the detection probability
    # Off in sim-v2, on from sim-v3: each column fired at its own time as the head spins (the
    # caller gives the column poses), and per-laser range offsets (m, standard deviation) and
    # intensity gains (relative spread), fixed per sensor like its calibration.
    rolling_shutter: bool = False
    laser_range_bias: float = 0.0
    laser_gain_spread: float = 0.0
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

    def laser_constants(self) -> tuple[np.ndarray, np.ndarray]:
        """(64,) range offsets (m) and (64,) intensity gains of the lasers."""
        g = np.random.default_rng(self.seed_offsets + 1)
        bias = g.normal(0.0, 1.0, 64) * self.laser_range_bias
        gain = 1.0 + g.uniform(-1.0, 1.0, 64) * self.laser_gain_spread
        return bias, gain

    def column_times(self) -> np.ndarray:
        """(azimuth_steps,) firing time of each column relative to the scan's time stamp (s):
        the head turns clockwise once per 0.1 s and passes straight ahead (+x) at the stamp."""
        W = self.azimuth_steps
        return ((np.arange(W) + 0.5) / W - 0.5) * 0.1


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
        verts = apply(np.linalg.inv(pose), soup.vertices).astype(np.float32)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(soup.triangles))
        if column_poses is not None:
            rel = np.linalg.inv(pose)[None] @ np.asarray(column_poses, float)   # column -> scan frame
            col = np.arange(len(self._dirs)) % m.azimuth_steps
            R, o = rel[col, :3, :3], rel[col, :3, 3]
            d = self._dirs
            dirs = np.stack([R[:, i, 0] * d[:, 0] + R[:, i, 1] * d[:, 1] + R[:, i, 2] * d[:, 2] for i in range(3)], 1)
            hit = scene.cast_rays(o3d.core.Tensor(np.concatenate([o, dirs], 1).astype(np.float32)))
            cast_dirs = dirs
        else:
            if self._rays is None:
                rays = np.concatenate([np.zeros_like(self._dirs), self._dirs], axis=1).astype(np.float32)
                self._rays = o3d.core.Tensor(rays)
            hit = scene.cast_rays(self._rays)
            cast_dirs = self._dirs
        rng_t = hit["t_hit"].numpy()
        ok = np.isfinite(rng_t) & (rng_t < m.max_range) & (rng_t > m.min_range)
        idx = np.flatnonzero(ok)
        r = rng_t[idx].astype(np.float64)
        tri = hit["primitive_ids"].numpy()[idx].astype(np.int64)
        n = hit["primitive_normals"].numpy()[idx]
        d = cast_dirs[idx]
        cos_inc = np.abs(n[:, 0] * d[:, 0] + n[:, 1] * d[:, 1] + n[:, 2] * d[:, 2])
        albedo = soup.tri_albedo[tri]
        # Detection: returned energy ~ albedo * (0.3 + 0.7 cos(incidence)) / r^2 against a soft
        # threshold, times the material's and the sensor's own drop-out, and a soft cut-off near
        # 80 m (KITTI's files hold no return beyond 80 m).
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
        pts = np.empty((len(idx), 4), np.float32)
        pts[:, :3] = self._dirs[idx] * r[:, None]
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
        el = np.deg2rad(hdl64e_elevations())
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
        instances = np.fromiter(boxes.keys(), dtype=np.int64)
        sel = np.isin(soup.tri_instance, instances)
        if not sel.any():
            return {}
        tris = soup.triangles[sel]
        used, inverse = np.unique(tris.reshape(-1), return_inverse=True)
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
        pairs = np.unique(ray_ids[ok] * base + inst[ok])
        counts = np.bincount(pairs % base)
        return {int(i): int(counts[i]) for i in np.flatnonzero(counts)}
