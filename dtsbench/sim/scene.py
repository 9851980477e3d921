"""A procedural street and the road users moving along it, drawn from one seeded generator.

The street runs along the world x axis (y left, z up, the road surface at z = 0): traffic lanes
(right-hand traffic: +x lanes at y < 0), optional bike lanes and parking lanes, kerbs and raised
sidewalks, building facades with set-backs, alleys and hedges, trees, poles, signs, bins and
bollards. Road users: parked cars, cars in every lane (each lane one speed, so they never
collide), pedestrians walking or standing on the sidewalks and crossing at zebra crossings,
cyclists at the road edge. The ego vehicle drives a right-hand lane at 8-14 m/s with a gentle
speed variation and a slight weave, so its path curves mildly; its pose at any time is exact.

``Scene.frame(t)`` returns the merged triangle soup of everything within sensor range at time t
and the actors' boxes; the sensor (``sensor.py``) casts the rays.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dtsbench.labels import OBJECTS
from dtsbench.sim import actors as A
from dtsbench.sim.mesh import Material, Part, TriangleSoup, box, cylinder, ellipsoid, merge, quad, rot_z

CAR, PEDESTRIAN, CYCLIST = (OBJECTS.index(n) for n in ("car", "pedestrian", "cyclist"))
KITTI_TYPES = {CAR: "Car", PEDESTRIAN: "Pedestrian", CYCLIST: "Cyclist"}

SENSOR_HEIGHT = 1.73          # KITTI's Velodyne above the road (m)
CULL_RANGE = 130.0            # geometry beyond this distance from the sensor is left out

ROAD = Material(0.16)
MARKING = Material(0.6)
SIDEWALK = Material(0.28)
KERB = Material(0.35)
GROUND = Material(0.22)
FOLIAGE = Material(0.5, 0.25)
BARK = Material(0.3)
POLE = Material(0.45)
SIGN = Material(0.9)


@dataclass
class Actor:
    """A road user: class, KITTI track id, box (h, w, l), and a piecewise-linear path.

    The path is a list of waypoints (t, x, y, z) with constant velocity between them (held at
    the ends); ``heading`` fixes the yaw when the actor stands still.
    """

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
        elif len(ts) > 1:
            # Held at an end: keep the heading of the nearest moving segment.
            seg = (0, 1) if t < ts[0] else (len(ts) - 2, len(ts) - 1)
            d = wp[seg[1], 1:3] - wp[seg[0], 1:3]
            if np.hypot(*d) > 1e-9:
                yaw = float(np.arctan2(d[1], d[0]))
        return pos, yaw, speed

    def distance(self, t: float) -> float:
        """Path length walked by time t (drives the gait / crank phase)."""
        wp = self.waypoints
        seg = np.hypot(np.diff(wp[:, 1]), np.diff(wp[:, 2]))
        cum = np.concatenate([[0.0], np.cumsum(seg)])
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
            _, _, speed = self.state(t)
            phase = st["phase0"] + 2 * np.pi * self.distance(t) / (1.35 * h / 1.75)
            stride = min(1.0, speed / 1.3)
            return A.pedestrian_parts(h, w, l, phase, stride, st["top"], st["legs"])
        phase = st["phase0"] + self.distance(t) / (0.34 * 2.6)
        return A.cyclist_parts(h, w, l, phase, st["top"], st["frame"])


@dataclass(frozen=True)
class StreetLayout:
    lane_width: float
    lanes_per_side: int
    bike_lane: float           # width of each bike lane (0: none)
    parking: tuple[float, float]  # parking lane width right (y<0) and left (0: none)
    sidewalk: tuple[float, float]
    kerb_height: float
    x_min: float
    x_max: float
    crossings: tuple[float, ...]

    def road_edge(self, side: int) -> float:
        """|y| of the kerb on a side (-1 right, +1 left)."""
        p = self.parking[0 if side < 0 else 1]
        return self.lanes_per_side * self.lane_width + self.bike_lane + p

    def lane_y(self, side: int, k: int) -> float:
        return side * (k + 0.5) * self.lane_width


@dataclass(frozen=True)
class FrameGeometry:
    """Everything the sensor needs at one instant."""

    soup: TriangleSoup
    boxes: dict[int, tuple[np.ndarray, float, tuple[float, float, float]]]  # track id -> (bottom centre, yaw, dims)
    classes: dict[int, int]  # track id -> class id


class Scene:
    """A street with its road users over ``duration`` seconds, from ``rng``."""

    def __init__(self, rng: np.random.Generator, duration: float):
        self.rng = rng
        self.duration = float(duration)
        self._ego_setup()
        self.layout = self._layout()
        self._static_chunks: list[tuple[float, TriangleSoup]] = []
        self._build_static()
        self.actors: list[Actor] = []
        self._place_parked_cars()
        self._place_traffic()
        self._place_pedestrians()
        self._place_cyclists()

    # ---------------------------------------------------------------- the ego vehicle
    def _ego_setup(self) -> None:
        r = self.rng
        self.ego_speed = float(r.uniform(8.0, 14.0))
        self.ego_dv = float(r.uniform(0.0, 1.5))
        self.ego_wv = 2 * np.pi / float(r.uniform(6.0, 14.0))
        self.ego_pv = float(r.uniform(0, 2 * np.pi))
        self.ego_ay = float(r.uniform(0.05, 0.3))
        self.ego_wy = 2 * np.pi / float(r.uniform(7.0, 16.0))
        self.ego_py = float(r.uniform(0, 2 * np.pi))

    def ego_xy(self, t: float) -> tuple[float, float, float]:
        """(x, y, yaw) of the ego vehicle's reference point (below the sensor) at time t."""
        v0, dv, wv, pv = self.ego_speed, self.ego_dv, self.ego_wv, self.ego_pv
        x = v0 * t + dv / wv * (np.cos(pv) - np.cos(wv * t + pv))
        y = self.ego_lane_y + self.ego_ay * np.sin(self.ego_wy * t + self.ego_py)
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

    # ---------------------------------------------------------------- the street
    def _layout(self) -> StreetLayout:
        r = self.rng
        travel = (self.ego_speed + self.ego_dv) * self.duration
        x_min, x_max = -CULL_RANGE - 20.0, travel + CULL_RANGE + 20.0
        lanes = int(r.choice([1, 2], p=[0.55, 0.45]))
        lane_w = float(r.uniform(3.0, 3.5))
        bike = float(r.choice([0.0, 1.5], p=[0.5, 0.5]))
        parking = tuple(float(r.choice([0.0, 2.2], p=[0.2, 0.8])) for _ in range(2))
        sidewalk = tuple(float(r.uniform(2.5, 5.5)) for _ in range(2))
        crossings = []
        x = x_min + float(r.uniform(30, 90))
        while x < x_max - 20:
            crossings.append(x)
            x += float(r.uniform(50, 130))
        self.ego_lane_y = -(0.5 * lane_w) if lanes == 1 else -(float(r.choice([0.5, 1.5])) * lane_w)
        return StreetLayout(lane_w, lanes, bike, parking, sidewalk, float(r.uniform(0.1, 0.16)),
                            x_min, x_max, tuple(crossings))

    def _build_static(self) -> None:
        """Background geometry, merged into chunks of 20 m along x for culling."""
        r = self.rng
        L = self.layout
        x0, x1 = L.x_min, L.x_max
        parts: list[tuple[float, Part]] = []   # (x centre, part)

        def add(p: Part) -> None:
            parts.append((float(p.vertices[:, 0].mean()), p))

        # Ground and road surface, cut along x into 20 m tiles.
        edges = np.arange(x0, x1 + 20.0, 20.0)
        for a, b in zip(edges[:-1], edges[1:]):
            add(quad([[a, -200, -0.02], [b, -200, -0.02], [b, 200, -0.02], [a, 200, -0.02]], GROUND))
            ry, ly = L.road_edge(-1), L.road_edge(1)
            add(quad([[a, -ry, 0.0], [b, -ry, 0.0], [b, ly, 0.0], [a, ly, 0.0]], ROAD))
        # Lane markings: dashed lines between lanes, a solid centre line.
        for side in (-1, 1):
            for k in range(1, L.lanes_per_side):
                y = side * k * L.lane_width
                for xs in np.arange(x0, x1, 9.0):
                    add(quad([[xs, y - 0.06, 0.004], [xs + 3, y - 0.06, 0.004], [xs + 3, y + 0.06, 0.004], [xs, y + 0.06, 0.004]], MARKING))
        for a, b in zip(edges[:-1], edges[1:]):
            add(quad([[a, -0.08, 0.004], [b, -0.08, 0.004], [b, 0.08, 0.004], [a, 0.08, 0.004]], MARKING))
        for xc in L.crossings:
            for ys in np.arange(-L.road_edge(-1) + 0.3, L.road_edge(1) - 0.3, 1.0):
                add(quad([[xc - 2, ys, 0.004], [xc + 2, ys, 0.004], [xc + 2, ys + 0.5, 0.004], [xc - 2, ys + 0.5, 0.004]], MARKING))
        # Sidewalks (their road-facing side is the kerb), facades and street furniture.
        for side in (-1, 1):
            edge = L.road_edge(side)
            sw = L.sidewalk[0 if side < 0 else 1]
            for a, b in zip(edges[:-1], edges[1:]):
                add(box((b - a, sw, L.kerb_height + 0.05), ((a + b) / 2, side * (edge + sw / 2), (L.kerb_height - 0.05) / 2), SIDEWALK))
            self._facades(add, side, edge + sw)
            self._furniture(add, side, edge, sw)
        # Chunk by x.
        xs = np.array([c for c, _ in parts])
        chunk = np.floor((xs - x0) / 20.0).astype(int)
        for c in np.unique(chunk):
            sel = [p for (p, k) in zip((p for _, p in parts), chunk) if k == c]
            self._static_chunks.append((x0 + (c + 0.5) * 20.0, merge([(sel, 0, 0)])))

    def _facades(self, add, side: int, front: float) -> None:
        r = self.rng
        L = self.layout
        x = L.x_min
        while x < L.x_max:
            length = float(r.uniform(8, 35))
            kind = r.random()
            if kind < 0.12:
                # An alley or a yard: a hedge or a fence along the sidewalk, a far wall behind.
                hedge_h = float(r.uniform(0.8, 1.8))
                add(box((length, 0.8, hedge_h), (x + length / 2, side * (front + 0.6), hedge_h / 2), FOLIAGE))
                back = float(r.uniform(8, 25))
                height = float(r.uniform(5, 15))
                add(box((length, 2.0, height), (x + length / 2, side * (front + back), height / 2), Material(float(r.uniform(0.2, 0.5)))))
            else:
                setback = float(r.uniform(0.0, 2.0)) if r.random() < 0.5 else 0.0
                height = float(r.uniform(6, 22))
                mat = Material(float(r.uniform(0.18, 0.6)))
                depth = 12.0
                add(box((length - 0.2, depth, height), (x + length / 2, side * (front + setback + depth / 2), height / 2), mat))
                if r.random() < 0.4:
                    # Shop windows on the ground floor: glass set back 0.6 m behind pillars.
                    add(box((length - 0.2, 0.1, 2.8), (x + length / 2, side * (front + setback - 0.05), 1.4), A.GLASS))
                if r.random() < 0.35 and height > 8:
                    # Balconies along the upper floors.
                    for z in np.arange(4.0, height - 2.0, 3.0):
                        for bx in np.arange(x + 2.0, x + length - 2.0, float(r.uniform(4, 7))):
                            add(box((2.2, 1.0, 1.0), (bx, side * (front + setback - 0.5), z + 0.5), mat))
            x += length

    def _furniture(self, add, side: int, edge: float, sw: float) -> None:
        r = self.rng
        L = self.layout
        y_kerb = side * (edge + 0.6)
        kz = L.kerb_height
        # Trees in a row near the kerb.
        if r.random() < 0.75:
            spacing = float(r.uniform(8, 16))
            for x in np.arange(L.x_min + r.uniform(0, spacing), L.x_max, spacing):
                if r.random() < 0.15:
                    continue
                trunk_h = float(r.uniform(1.8, 3.2))
                add(cylinder(float(r.uniform(0.1, 0.22)), trunk_h, BARK, segments=8).transformed(np.eye(3), np.array([x, y_kerb, kz])))
                rx, rz = float(r.uniform(1.3, 3.0)), float(r.uniform(1.3, 2.6))
                add(ellipsoid((rx, rx * r.uniform(0.8, 1.2), rz), (x, y_kerb + side * 0.2, kz + trunk_h + 0.7 * rz), FOLIAGE))
        # Street lights and signs.
        for x in np.arange(L.x_min + r.uniform(0, 30), L.x_max, float(r.uniform(22, 38))):
            hgt = float(r.uniform(5.5, 8.5))
            add(cylinder(0.09, hgt, POLE, segments=8).transformed(np.eye(3), np.array([x, side * (edge + 0.3), kz])))
            add(box((0.6, 1.2, 0.15), (x, side * (edge - 0.2), kz + hgt), POLE))
        for x in r.uniform(L.x_min, L.x_max, size=int((L.x_max - L.x_min) / 40)):
            add(cylinder(0.04, 2.4, POLE, segments=6).transformed(np.eye(3), np.array([x, side * (edge + 0.4), kz])))
            add(box((0.03, 0.6, 0.6), (x, side * (edge + 0.4), kz + 2.2), SIGN))
        # Bins, bollards, benches: small things a network may take for a person.
        for x in r.uniform(L.x_min, L.x_max, size=int((L.x_max - L.x_min) / 15)):
            k = r.random()
            y = side * (edge + float(r.uniform(0.3, sw - 0.4)))
            if k < 0.4:
                add(cylinder(0.1, 1.0, POLE, segments=8).transformed(np.eye(3), np.array([x, y, kz])))
            elif k < 0.7:
                add(cylinder(0.3, 1.05, Material(float(r.uniform(0.1, 0.5))), segments=10).transformed(np.eye(3), np.array([x, y, kz])))
            elif k < 0.85:
                add(box((1.8, 0.5, 0.45), (x, y, kz + 0.225), Material(0.3)))
            else:
                # A bush.
                rr = float(r.uniform(0.4, 0.9))
                add(ellipsoid((rr, rr, rr * 0.8), (x, side * (edge + sw - rr), kz + rr * 0.7), FOLIAGE))

    # ---------------------------------------------------------------- the road users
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
            y = side * (L.road_edge(side) - p / 2)
            x = L.x_min + float(r.uniform(0, 10))
            while x < L.x_max:
                dims = A.sample_car_dims(r)
                x += dims[2] / 2
                if r.random() > 0.35 and not any(abs(x - c) < 6 for c in L.crossings):
                    heading = (0.0 if side < 0 else np.pi) + float(r.normal(0, 0.03))
                    pos = [0.0, x, y + float(r.normal(0, 0.12)), 0.0]
                    self._new_actor(CAR, dims, [pos], heading, self._car_style())
                x += dims[2] / 2 + float(r.uniform(0.6, 3.0))

    def _lane_cars(self, y: float, direction: int, speed: float, gap_min: float, avoid=None) -> None:
        r = self.rng
        L = self.layout
        T = self.duration
        span0 = L.x_min - speed * T
        span1 = L.x_max + speed * T
        x = span0 + float(r.uniform(0, 30))
        while x < span1:
            dims = A.sample_car_dims(r)
            x += dims[2] / 2
            if avoid is None or not avoid(x):
                x_start = x
                x_end = x + direction * speed * T
                wp = [[0.0, x_start, y, 0.0], [T, x_end, y, 0.0]]
                self._new_actor(CAR, dims, wp, 0.0 if direction > 0 else np.pi, self._car_style())
            x += dims[2] / 2 + gap_min + float(r.exponential(25.0))

    def _place_traffic(self) -> None:
        r = self.rng
        L = self.layout
        for side in (-1, 1):
            direction = 1 if side < 0 else -1
            for k in range(L.lanes_per_side):
                y = L.lane_y(side, k)
                if abs(y - self.ego_lane_y) < 1e-6:
                    # The ego's own lane: same mean speed as the ego, never within 12 m of it.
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
            n = int(r.poisson((L.x_max - L.x_min) / 100 * r.uniform(3, 12)))
            for _ in range(n):
                x = float(r.uniform(L.x_min, L.x_max))
                y = side * (edge + float(r.uniform(0.5, sw - 0.4)))
                group = 2 if r.random() < 0.25 else 1
                standing = r.random() < 0.25
                speed = 0.0 if standing else float(r.uniform(0.8, 1.7))
                direction = 1.0 if r.random() < 0.5 else -1.0
                for g in range(group):
                    ay = float(np.clip(abs(y) + 0.7 * g, edge + 0.3, edge + sw - 0.3))
                    yy = side * ay
                    wp = [[0.0, x, yy, kz], [T, x + direction * speed * T, yy, kz]]
                    heading = 0.0 if direction > 0 else np.pi
                    if standing:
                        heading = float(r.uniform(-np.pi, np.pi))
                    self._new_actor(PEDESTRIAN, A.sample_pedestrian_dims(r), wp, heading, self._ped_style())
        # People crossing the road at the zebra crossings.
        for xc in L.crossings:
            for _ in range(int(r.poisson(1.5))):
                ry, ly = L.road_edge(-1) + 0.4, L.road_edge(1) + 0.4
                start_side = -1 if r.random() < 0.5 else 1
                y0, y1 = (-ry, ly) if start_side < 0 else (ly, -ry)
                speed = float(r.uniform(1.0, 1.6))
                t0 = float(r.uniform(-5.0, T))
                t1 = t0 + abs(y1 - y0) / speed
                x = xc + float(r.uniform(-1.5, 1.5))
                # Step down from the kerb onto the road and up again on the far side.
                ys = np.linspace(y0, y1, 12)
                ts = np.linspace(t0, t1, 12)
                zs = np.where((ys > -L.road_edge(-1)) & (ys < L.road_edge(1)), 0.0, kz)
                wp = np.column_stack([ts, np.full(12, x), ys, zs])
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
            n = int(r.poisson((L.x_max - L.x_min) / 100 * r.uniform(0.8, 2.5)))
            for _ in range(n):
                speed = float(r.uniform(3.0, 7.0))
                x = float(r.uniform(L.x_min - speed * T, L.x_max))
                yy = y + float(r.normal(0, 0.05))
                wp = [[0.0, x, yy, 0.0], [T, x + direction * speed * T, yy, 0.0]]
                style = {"top": float(r.choice(A.CLOTHES)), "frame": float(r.uniform(0.2, 0.7)), "phase0": float(r.uniform(0, 2 * np.pi))}
                self._new_actor(CYCLIST, A.sample_cyclist_dims(r), wp, 0.0 if direction > 0 else np.pi, style)

    # ---------------------------------------------------------------- one instant
    def frame(self, t: float) -> FrameGeometry:
        """The merged geometry within ``CULL_RANGE`` of the sensor at time t, and the actors' boxes."""
        sx, sy, _ = self.ego_xy(t)
        groups: list[tuple[list[Part], int, int]] = []
        for xc, soup in self._static_chunks:
            if abs(xc - sx) < CULL_RANGE + 15.0:
                groups.append(soup)  # type: ignore[arg-type]
        boxes, classes = {}, {}
        actor_groups = []
        for a in self.actors:
            pos, yaw, _ = a.state(t)
            if np.hypot(pos[0] - sx, pos[1] - sy) > CULL_RANGE:
                continue
            rot = rot_z(yaw)
            posed = [p.transformed(rot, pos) for p in a.parts(t)]
            actor_groups.append((posed, a.class_id, a.track_id + 1))
            boxes[a.track_id] = (pos, yaw, a.dims)
            classes[a.track_id] = a.class_id
        static = _concat_soups(groups)
        dynamic = merge(actor_groups) if actor_groups else None
        soup = static if dynamic is None else _concat_soups([static, dynamic])
        return FrameGeometry(soup, boxes, classes)


def _concat_soups(soups: list[TriangleSoup]) -> TriangleSoup:
    offsets = np.cumsum([0] + [len(s.vertices) for s in soups[:-1]])
    return TriangleSoup(
        np.concatenate([s.vertices for s in soups]),
        np.concatenate([s.triangles + np.uint32(o) for s, o in zip(soups, offsets)]),
        np.concatenate([s.tri_class for s in soups]),
        np.concatenate([s.tri_instance for s in soups]),
        np.concatenate([s.tri_albedo for s in soups]),
        np.concatenate([s.tri_dropout for s in soups]),
    )
