"""The road users of a street and their paths: parked cars, cars in every lane (one speed per lane,
so they never collide; the ego's lane at the ego's mean speed, never near it), cars waiting at
junctions, pedestrians on the sidewalks and at the crossings, cyclists at the road edge.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dtsbench.labels import OBJECTS
from dtsbench.sim import actors as A
from dtsbench.sim.mesh import Part

CAR, PEDESTRIAN, CYCLIST = (OBJECTS.index(n) for n in ("car", "pedestrian", "cyclist"))
KITTI_TYPES = {CAR: "Car", PEDESTRIAN: "Pedestrian", CYCLIST: "Cyclist"}


@dataclass
class Actor:
    """A road user: class, KITTI track id, box (h, w, l), and a path of waypoints (t, x, y, z) with
    constant velocity between them (held at the ends); ``heading``: the yaw when standing still."""

    class_id: int
    track_id: int
    dims: tuple[float, float, float]
    waypoints: np.ndarray                    # (K, 4): t, x, y, z
    heading: float
    style: dict = field(default_factory=dict)
    _rigid: list[Part] | None = None

    def state(self, t: float) -> tuple[np.ndarray, float, float]:
        """(position (3,), yaw, speed) at time t."""
        wp = self.waypoints
        ts = wp[:, 0]
        pos = np.array([np.interp(t, ts, wp[:, k]) for k in (1, 2, 3)])
        k = int(np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 2)) if len(ts) > 1 else 0
        yaw, speed = self.heading, 0.0
        if len(ts) > 1 and ts[0] <= t <= ts[-1]:
            d = wp[k + 1, 1:3] - wp[k, 1:3]
            dt = wp[k + 1, 0] - wp[k, 0]
            if dt > 0 and np.hypot(*d) > 1e-9:
                yaw = float(np.arctan2(d[1], d[0]))
                speed = float(np.hypot(*d) / dt)
        elif len(ts) > 1:   # held at an end: the heading of the nearest segment
            seg = (0, 1) if t < ts[0] else (len(ts) - 2, len(ts) - 1)
            d = wp[seg[1], 1:3] - wp[seg[0], 1:3]
            if np.hypot(*d) > 1e-9:
                yaw = float(np.arctan2(d[1], d[0]))
        return pos, yaw, speed

    def distance(self, t: float) -> float:
        """Path length walked by time t (drives the gait / crank phase)."""
        wp = self.waypoints
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(wp[:, 1]), np.diff(wp[:, 2])))])
        return float(np.interp(t, wp[:, 0], cum))

    def parts(self, t: float) -> list[Part]:
        """The actor's parts in its local frame at time t."""
        h, w, l = self.dims
        st = self.style
        if self.class_id == CAR:
            if self._rigid is None:
                self._rigid = A.car_parts(h, w, l, st["paint"], st["shape"])
            return self._rigid
        if self.class_id == PEDESTRIAN:
            if self._rigid is None:
                self._rigid = A.pedestrian_body(h, w, l, st["top"])
            _, _, speed = self.state(t)
            phase = st["phase0"] + 2 * np.pi * self.distance(t) / (1.35 * h / 1.75)
            return self._rigid + A.pedestrian_limbs(h, w, l, phase, min(1.0, speed / 1.3), st["top"], st["legs"])
        if self._rigid is None:
            self._rigid = A.cyclist_rigid(h, w, l, st["top"], st["frame"])
        phase = st["phase0"] + self.distance(t) / (0.34 * 2.6)
        return self._rigid + A.cyclist_legs(h, w, l, phase, st["top"])


class Traffic:
    """Every road user of ``street`` over ``duration`` seconds (``actors``, track id = index),
    drawn from ``rng`` on construction; ``ego`` gives the ego's speed profile (mean speed,
    amplitude and angular frequency of its variation) so that its own lane is kept clear."""

    def __init__(self, rng: np.random.Generator, street, duration: float, ego: tuple[float, float, float]):
        self.rng = rng
        self.street = street
        self.layout = street.layout
        self.ego_lane_y = street.ego_lane_y
        self.ego_speed, self.ego_dv, self.ego_wv = ego
        self.duration = float(duration)
        self.actors: list[Actor] = []
        self._place_parked_cars()
        self._place_traffic()
        self._place_pedestrians()
        self._place_cyclists()

    def _new_actor(self, class_id: int, dims, waypoints, heading: float, style: dict) -> Actor:
        a = Actor(class_id, len(self.actors), tuple(dims), np.asarray(waypoints, float), float(heading), style)
        self.actors.append(a)
        return a
    def _car_style(self) -> dict:
        return {"paint": float(self.rng.choice(A.CAR_PAINTS)), "shape": float(self.rng.random())}
    def _place_parked_cars(self) -> None:
        r = self.rng
        L = self.layout
        for side in (-1, 1):
            p = L.parking[0 if side < 0 else 1]
            if p == 0:
                continue
            occupancy = float(r.uniform(0.35, 0.8))
            y = side * (L.road_edge(side) - p / 2)
            x = L.x_min + float(r.uniform(0, 10))
            while x < L.x_max:
                dims = A.sample_car_dims(r)
                x += dims[2] / 2
                free = not any(abs(x - c) < 6 for c in L.crossings) and not self.street.in_junction(x, side, 4.0)
                if r.random() < occupancy and free:
                    heading = (0.0 if side < 0 else np.pi) + float(r.normal(0, 0.03))
                    pos = [0.0, x, y + float(r.normal(0, 0.12)), 0.0]
                    self._new_actor(CAR, dims, [pos], heading, self._car_style())
                x += dims[2] / 2 + float(r.uniform(0.6, 3.0))
        T = self.duration   # cars parked along the side streets, and cars driving up to the junction
        for jx, jw, jsw, jside in L.junctions:
            for side in ((-1, 1) if jside == 0 else (jside,)):
                yy = L.road_edge(side) + L.sidewalk[0 if side < 0 else 1] + 8.0
                while yy < 80.0:
                    dims = A.sample_car_dims(r)
                    if r.random() < 0.5:
                        pos = [0.0, jx + (jw - 1.1) * float(r.choice([-1, 1])), side * (yy + dims[2] / 2), 0.0]
                        self._new_actor(CAR, dims, [pos], side * np.pi / 2 + float(r.normal(0, 0.03)), self._car_style())
                    yy += dims[2] + float(r.uniform(0.8, 4.0))
                if r.random() < 0.6:   # drives towards the main street and waits at the stop line
                    dims = A.sample_car_dims(r)
                    stop = side * (L.road_edge(side) + 1.0 + dims[2] / 2)
                    speed = float(r.uniform(5, 10))
                    t_stop = float(r.uniform(0, T))
                    start = stop + side * speed * max(t_stop, 0.1)
                    wp = [[0.0, jx + jw / 2 * side * -1, start, 0.0], [max(t_stop, 0.1), jx + jw / 2 * side * -1, stop, 0.0]]
                    self._new_actor(CAR, dims, wp, -side * np.pi / 2, self._car_style())
    def _lane_cars(self, y: float, direction: int, speed: float, gap_min: float, avoid=None) -> None:
        r = self.rng
        L = self.layout
        T = self.duration
        x = L.x_min - speed * T + float(r.uniform(0, 30))
        while x < L.x_max + speed * T:
            dims = A.sample_car_dims(r)
            x += dims[2] / 2
            if avoid is None or not avoid(x):
                wp = [[0.0, x, y, 0.0], [T, x + direction * speed * T, y, 0.0]]
                self._new_actor(CAR, dims, wp, 0.0 if direction > 0 else np.pi, self._car_style())
            x += dims[2] / 2 + gap_min + float(r.exponential(25.0))
    def _place_traffic(self) -> None:
        r = self.rng
        L = self.layout
        for side in (-1, 1):
            direction = 1 if side < 0 else -1
            for k in range(L.lanes_per_side):
                y = L.lane_y(side, k)
                if abs(y - self.ego_lane_y) < 1e-6:   # the ego's lane: its mean speed, never within 12 m
                    margin = 12.0 + 2 * self.ego_dv / self.ego_wv
                    self._lane_cars(y, 1, self.ego_speed, 8.0, avoid=lambda x: -margin - 5 < x < margin)
                else:
                    self._lane_cars(y, direction, float(r.uniform(6.0, 15.0)), 6.0)
    def _place_pedestrians(self) -> None:
        r = self.rng
        L = self.layout
        T = self.duration
        kz = L.kerb_height
        for side in (-1, 1):
            edge = L.road_edge(side)
            sw = L.sidewalk[0 if side < 0 else 1]
            for _ in range(int(r.poisson((L.x_max - L.x_min) / 100 * r.uniform(3, 12)))):
                x = float(r.uniform(L.x_min, L.x_max))
                y = side * (edge + float(r.uniform(0.5, sw - 0.4)))
                group = 2 if r.random() < 0.25 else 1
                standing = r.random() < 0.25
                speed = 0.0 if standing else float(r.uniform(0.8, 1.7))
                direction = 1.0 if r.random() < 0.5 else -1.0
                for g in range(group):
                    yy = side * float(np.clip(abs(y) + 0.7 * g, edge + 0.3, edge + sw - 0.3))
                    wp = [[0.0, x, yy, kz], [T, x + direction * speed * T, yy, kz]]
                    heading = float(r.uniform(-np.pi, np.pi)) if standing else (0.0 if direction > 0 else np.pi)
                    self._new_actor(PEDESTRIAN, A.sample_pedestrian_dims(r), wp, heading, self._ped_style())
        for xc in L.crossings:
            for _ in range(int(r.poisson(1.5))):
                ry, ly = L.road_edge(-1) + 0.4, L.road_edge(1) + 0.4
                y0, y1 = (-ry, ly) if r.random() < 0.5 else (ly, -ry)   # from the right or the left kerb
                speed = float(r.uniform(1.0, 1.6))
                t0 = float(r.uniform(-5.0, T))
                x = xc + float(r.uniform(-1.5, 1.5))   # down from the kerb onto the road, up on the far side
                ys = np.linspace(y0, y1, 12)
                zs = np.where((ys > -L.road_edge(-1)) & (ys < L.road_edge(1)), 0.0, kz)
                wp = np.column_stack([np.linspace(t0, t0 + abs(y1 - y0) / speed, 12), np.full(12, x), ys, zs])
                self._new_actor(PEDESTRIAN, A.sample_pedestrian_dims(r), wp, np.pi / 2 * np.sign(y1 - y0), self._ped_style())
    def _ped_style(self) -> dict:
        r = self.rng
        return {"top": float(r.choice(A.CLOTHES)), "legs": float(r.choice(A.CLOTHES)), "phase0": float(r.uniform(0, 2 * np.pi))}
    def _place_cyclists(self) -> None:
        r = self.rng
        L = self.layout
        T = self.duration
        for side in (-1, 1):
            direction = 1 if side < 0 else -1
            y = side * (L.lanes_per_side * L.lane_width + (L.bike_lane / 2 if L.bike_lane else -0.3))
            for _ in range(int(r.poisson((L.x_max - L.x_min) / 100 * r.uniform(0.8, 2.5)))):
                speed = float(r.uniform(3.0, 7.0))
                x = float(r.uniform(L.x_min - speed * T, L.x_max))
                yy = y + float(r.normal(0, 0.05))
                wp = [[0.0, x, yy, 0.0], [T, x + direction * speed * T, yy, 0.0]]
                style = {"top": float(r.choice(A.CLOTHES)), "frame": float(r.uniform(0.2, 0.7)), "phase0": float(r.uniform(0, 2 * np.pi))}
                self._new_actor(CYCLIST, A.sample_cyclist_dims(r), wp, 0.0 if direction > 0 else np.pi, style)
