"""A scene: a procedural street with its road users (one seeded generator), and the ego vehicle's
exact path through it (a right-hand lane at 8-14 m/s, a gentle speed variation and a slight weave).
``Scene.frame(t)`` is the merged triangle soup within sensor range at time t, and the actors' boxes.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dtsbench.sim.mesh import Part, TriangleSoup, merge, rot_z
from dtsbench.sim.street import Street
from dtsbench.sim.traffic import CAR, KITTI_TYPES, Actor, Traffic  # noqa: F401 (CAR, KITTI_TYPES: importable here)

SENSOR_HEIGHT = 1.73          # KITTI's Velodyne above the road (m)
CULL_RANGE = 130.0            # geometry beyond this distance from the sensor is left out


@dataclass(frozen=True)
class FrameGeometry:
    """Everything the sensor needs at one instant."""

    soup: TriangleSoup
    boxes: dict[int, tuple[np.ndarray, float, tuple[float, float, float]]]  # track id -> (bottom centre, yaw, dims)
    classes: dict[int, int]  # track id -> class id
    times: dict[int, float] = field(default_factory=dict)  # track id -> time it is posed at (rolling shutter)


class Scene:
    """A street with its road users over ``duration`` seconds, from ``rng``."""

    def __init__(self, rng: np.random.Generator, duration: float, clutter: bool = False):
        self.duration = float(duration)
        self.ego_speed = float(rng.uniform(8.0, 14.0))
        self.ego_dv = float(rng.uniform(0.0, 1.5))
        self.ego_wv = 2 * np.pi / float(rng.uniform(6.0, 14.0))
        self.ego_pv = float(rng.uniform(0, 2 * np.pi))
        self.ego_ay = float(rng.uniform(0.05, 0.3))
        self.ego_wy = 2 * np.pi / float(rng.uniform(7.0, 16.0))
        self.ego_py = float(rng.uniform(0, 2 * np.pi))
        travel = (self.ego_speed + self.ego_dv) * self.duration
        self.street = Street(rng, -CULL_RANGE - 20.0, travel + CULL_RANGE + 20.0, clutter=clutter)
        self.static_chunks: list[tuple[float, TriangleSoup]] = self.street.build()
        self.actors: list[Actor] = Traffic(rng, self.street, self.duration,
                                           (self.ego_speed, self.ego_dv, self.ego_wv)).actors

    def ego_xy(self, t: float) -> tuple[float, float, float]:
        """(x, y, yaw) of the ego vehicle's reference point (below the sensor) at time t."""
        v0, dv, wv, pv = self.ego_speed, self.ego_dv, self.ego_wv, self.ego_pv
        x = v0 * t + dv / wv * (np.cos(pv) - np.cos(wv * t + pv))
        y = self.street.ego_lane_y + self.ego_ay * np.sin(self.ego_wy * t + self.ego_py)
        dx = v0 + dv * np.sin(wv * t + pv)
        dy = self.ego_ay * self.ego_wy * np.cos(self.ego_wy * t + self.ego_py)
        return float(x), float(y), float(np.arctan2(dy, dx))

    def sensor_pose(self, t: float) -> np.ndarray:
        """4x4 Velodyne-to-world pose at time t (exact)."""
        x, y, yaw = self.ego_xy(t)
        T = np.eye(4)
        T[:3, :3] = rot_z(yaw)
        T[:3, 3] = (x, y, SENSOR_HEIGHT)
        return T

    def ego_poses(self, ts: np.ndarray) -> np.ndarray:
        """(len(ts), 4, 4) Velodyne-to-world poses at times ts (``sensor_pose`` for many times)."""
        t = np.asarray(ts, float)
        v0, dv, wv, pv = self.ego_speed, self.ego_dv, self.ego_wv, self.ego_pv
        x = v0 * t + dv / wv * (np.cos(pv) - np.cos(wv * t + pv))
        y = self.street.ego_lane_y + self.ego_ay * np.sin(self.ego_wy * t + self.ego_py)
        yaw = np.arctan2(self.ego_ay * self.ego_wy * np.cos(self.ego_wy * t + self.ego_py), v0 + dv * np.sin(wv * t + pv))
        T = np.tile(np.eye(4), (len(t), 1, 1))
        c, s = np.cos(yaw), np.sin(yaw)
        T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
        T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = x, y, SENSOR_HEIGHT
        return T

    def frame(self, t: float, time_of=None) -> FrameGeometry:
        """The merged geometry within ``CULL_RANGE`` of the sensor at time t, and the actors' boxes.
        ``time_of`` (rolling shutter): an actor's world position at t -> the time the sensor sees
        it, at which the actor is posed (and boxed) instead."""
        sx, sy, _ = self.ego_xy(t)
        groups = [soup for xc, soup in self.static_chunks if abs(xc - sx) < CULL_RANGE + 15.0]
        boxes, classes, times = {}, {}, {}
        actor_groups: list[tuple[list[Part], int, int]] = []
        for a in self.actors:
            pos, yaw, _ = a.state(t)
            if np.hypot(pos[0] - sx, pos[1] - sy) > CULL_RANGE:
                continue
            ta = t
            if time_of is not None:
                ta = float(time_of(pos))
                pos, yaw, _ = a.state(ta)
            rot = rot_z(yaw)
            actor_groups.append(([p.transformed(rot, pos) for p in a.parts(ta)], a.class_id, a.track_id + 1))
            boxes[a.track_id] = (pos, yaw, a.dims)
            classes[a.track_id] = a.class_id
            times[a.track_id] = ta
        static = _concat_soups(groups)
        soup = _concat_soups([static, merge(actor_groups)]) if actor_groups else static
        return FrameGeometry(soup, boxes, classes, times)


def _concat_soups(soups: list[TriangleSoup]) -> TriangleSoup:
    offsets = np.cumsum([0] + [len(s.vertices) for s in soups[:-1]])
    return TriangleSoup(np.concatenate([s.vertices for s in soups]),
                        np.concatenate([s.triangles + np.uint32(o) for s, o in zip(soups, offsets)]),
                        *(np.concatenate([getattr(s, k) for s in soups])
                          for k in ("tri_class", "tri_instance", "tri_albedo", "tri_dropout")))
