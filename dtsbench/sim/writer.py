"""Simulate sequences and write them in the KITTI tracking layout, with exact per-point labels.

Sequence ``SSSS`` goes under ``root/training/``: ``velodyne/SSSS/FFFFFF.bin`` (sensor frame),
``point_labels/SSSS/FFFFFF.label`` (OBJECTS class, 0xFFFF outside the camera image, | (track id +
1) << 16), ``label_02``, ``calib`` (KITTI's sequence 0000) and ``oxts`` ``SSSS.txt``. Every file is
written atomically; the same seed gives the same bytes.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dtsbench.runtime.atomic import atomic_write_bytes
from dtsbench.errors import DtsbenchError
from dtsbench.sim import kitti_format as K
from dtsbench.sim.scene import KITTI_TYPES, Scene
from dtsbench.sim.sensor import IGNORE_LABEL, Lidar, SensorModel

FRAME_DT = 0.1
SENSORS = {
    2: SensorModel(),
    3: SensorModel(rolling_shutter=True, laser_range_bias=0.012, laser_gain_spread=0.15),
    4: SensorModel(rolling_shutter=True, laser_range_bias=0.012, laser_gain_spread=0.15,
                   measured_lasers=True, kitti_reflectance=True, exact_hits=True),
}
SIM_VERSIONS = tuple(SENSORS)
"""Versions of the generated data; a published version's bytes never change (a change to the
simulator goes behind a new version). 2: the base sensor; 3: rolling shutter, per-laser range
offsets and gains; 4: KITTI's measured HDL-64E (``dtsbench.sim.hdl64e``), hits recomputed exactly
(the same bytes on every CPU), street clutter."""


@dataclass(frozen=True, eq=False)
class SimFrame:
    """Points (N, 4) float32 in the sensor frame, the 4x4 sensor-to-world pose, per-point class
    (OBJECTS) and instance, the camera field-of-view mask, and the frame's label_02 lines."""

    points: np.ndarray
    pose: np.ndarray
    classes: np.ndarray
    instances: np.ndarray
    in_fov: np.ndarray
    label_lines: list[str]

    def label_words(self) -> np.ndarray:
        """The .label side-file words: class (0xFFFF outside the camera image) | instance << 16."""
        cls = np.where(self.in_fov, self.classes, IGNORE_LABEL).astype(np.uint32)
        return (cls | (self.instances.astype(np.uint32) << np.uint32(16))).astype("<u4")


class SequenceSimulator:
    """A scene and a sensor for one sequence, both drawn from one seed."""

    def __init__(self, seed: int | np.random.SeedSequence, frames: int, sim_version: int = 2):
        if sim_version not in SIM_VERSIONS:
            raise DtsbenchError(f"unknown simulator version {sim_version}; known: {', '.join(map(str, SIM_VERSIONS))}")
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(int(seed))
        scene_ss, sensor_ss = ss.spawn(2)
        self.frames = int(frames)
        self.scene = Scene(np.random.default_rng(scene_ss), duration=max(self.frames - 1, 1) * FRAME_DT,
                           clutter=sim_version >= 4)
        self.lidar = Lidar(SENSORS[sim_version])
        self.rng = np.random.default_rng(sensor_ss)

    def frame(self, index: int) -> SimFrame:
        t = index * FRAME_DT
        pose = self.scene.sensor_pose(t)
        if self.lidar.model.rolling_shutter:
            m = self.lidar.model
            dt = m.column_times()
            T_inv = np.linalg.inv(pose)

            def time_of(p):
                q = T_inv[:3, :3] @ p + T_inv[:3, 3]
                col = int(np.clip((np.pi - np.arctan2(q[1], q[0])) / (2 * np.pi) * m.azimuth_steps, 0, m.azimuth_steps - 1))
                return t + dt[col]

            geo = self.scene.frame(t, time_of=time_of)
            sweep = self.lidar.scan(geo.soup, pose, self.rng, column_poses=self.scene.ego_poses(t + dt))
        else:
            geo = self.scene.frame(t)
            sweep = self.lidar.scan(geo.soup, pose, self.rng)
        fov = K.camera_fov(sweep.points)
        lines = self._labels(index, geo, pose, sweep, fov)
        return SimFrame(sweep.points, pose, sweep.classes, sweep.instances, fov, lines)

    def _labels(self, index, geo, pose, sweep, fov) -> list[str]:
        present = np.unique(sweep.instances[fov & (sweep.instances > 0)])
        if len(present) == 0:
            return []
        visible = np.bincount(sweep.raw_instances, minlength=int(present.max()) + 1)
        T_velo_world = np.linalg.inv(pose)
        cam_to_velo = np.linalg.inv(K.velo_to_cam_rect())
        placed = {}
        for inst in present:
            track = int(inst) - 1
            bottom, yaw, dims = geo.boxes[track]
            T_vw = T_velo_world
            if self.lidar.model.rolling_shutter:   # boxed in the sensor frame of the instant the beam passed it
                T_vw = np.linalg.inv(self.scene.sensor_pose(geo.times[track]))
            loc, ry = K.box_to_camera(bottom, yaw, T_vw)
            placed[int(inst)] = (track, dims, loc, ry, K.box_corners_cam(loc, ry, dims))
        through = self.lidar.rays_through(
            geo.soup, pose, {i: corners @ cam_to_velo[:3, :3].T + cam_to_velo[:3, 3] for i, (*_, corners) in placed.items()})
        lines = []
        for inst, (track, dims, loc, ry, corners) in placed.items():
            bbox, trunc = K.image_box(corners)
            trunc_level = 0 if trunc < 0.1 else (1 if trunc < 0.5 else 2)
            frac = visible[inst] / max(through.get(int(inst), 0), 1)
            occ = 0 if frac >= 0.75 else (1 if frac >= 0.35 else 2)
            alpha = K.wrap_angle(ry - np.arctan2(loc[0], loc[2]))
            lines.append(K.label_line(index, track, KITTI_TYPES[geo.classes[track]], trunc_level, occ,
                                      alpha, bbox, dims, loc, K.wrap_angle(ry)))
        return lines


def write_sequence(root: str | os.PathLike[str], seq_id: str, seed, frames: int, progress=None,
                   sim_version: int = 2) -> Path:
    """Simulate ``frames`` frames from ``seed`` and write sequence ``seq_id`` under root/training."""
    train = Path(root) / "training"
    sim = SequenceSimulator(seed, frames, sim_version=sim_version)
    atomic_write_bytes(train / "calib" / f"{seq_id}.txt", K.calib_text().encode())
    poses, label_lines = [], []
    for i in range(sim.frames):
        fr = sim.frame(i)
        atomic_write_bytes(train / "velodyne" / seq_id / f"{i:06d}.bin", fr.points.astype("<f4").tobytes())
        atomic_write_bytes(train / "point_labels" / seq_id / f"{i:06d}.label", fr.label_words().tobytes())
        poses.append(fr.pose)
        label_lines.extend(fr.label_lines)
        if progress is not None:
            progress(1)
    atomic_write_bytes(train / "label_02" / f"{seq_id}.txt", ("\n".join(label_lines) + ("\n" if label_lines else "")).encode())
    atomic_write_bytes(train / "oxts" / f"{seq_id}.txt", K.oxts_text(K.oxts_records(np.asarray(poses))).encode())
    return train


def sequence_seed(seed: int, index: int) -> np.random.SeedSequence:
    """The seed of the index-th sequence of a run seeded with ``seed``."""
    return np.random.SeedSequence([int(seed), int(index)])


def simulate(out: str | os.PathLike[str], sequences: int = 1, frames: int = 100, seed: int = 0,
             progress: bool = False, sim_version: int = 2) -> Path:
    """Write ``sequences`` simulated sequences of ``frames`` frames each into ``out`` (a KITTI
    tracking root); sequence k (0-based) is seeded by (seed, k)."""
    from dtsbench.runtime.progress import progress_bar as tqdm

    out = Path(out)
    bar = tqdm(total=sequences * frames, desc="simulating", unit="scan", disable=not progress)
    try:
        for k in range(sequences):
            write_sequence(out, f"{k:04d}", sequence_seed(seed, k), frames, progress=bar.update,
                           sim_version=sim_version)
    finally:
        bar.close()
    return out
