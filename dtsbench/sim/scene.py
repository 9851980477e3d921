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

ROAD = Material(0.27)
MARKING = Material(0.7)
SIDEWALK = Material(0.38)
KERB = Material(0.4)
GROUND = Material(0.35)
FOLIAGE = Material(0.42, 0.25)
BARK = Material(0.3)
POLE = Material(0.3)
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
            if self._rigid is None:
                self._rigid = A.pedestrian_body(h, w, l, st["top"])
            _, _, speed = self.state(t)
            phase = st["phase0"] + 2 * np.pi * self.distance(t) / (1.35 * h / 1.75)
            stride = min(1.0, speed / 1.3)
            return self._rigid + A.pedestrian_limbs(h, w, l, phase, stride, st["top"], st["legs"])
        if self._rigid is None:
            self._rigid = A.cyclist_rigid(h, w, l, st["top"], st["frame"])
        phase = st["phase0"] + self.distance(t) / (0.34 * 2.6)
        return self._rigid + A.cyclist_legs(h, w, l, phase, st["top"])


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
    junctions: tuple[tuple[float, float, float, int], ...] = ()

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
    times: dict[int, float] = field(default_factory=dict)  # track id -> time it is posed at (rolling shutter)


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
        parking = tuple(float(r.choice([0.0, 2.2], p=[0.25, 0.75])) for _ in range(2))
        sidewalk = tuple(float(r.uniform(2.5, 5.5)) for _ in range(2))
        # Side streets: (x centre, half width of their road, sidewalk width, sides (-1, 1 or 0 both)).
        junctions = []
        x = x_min + float(r.uniform(20, 120))
        while x < x_max - 30:
            junctions.append((x, float(r.uniform(3.0, 4.5)), float(r.uniform(2.0, 3.5)), int(r.choice([-1, 0, 1]))))
            x += float(r.uniform(90, 220))
        # Zebra crossings: beside most junctions, and a few between them.
        crossings = [jx - jw - jsw - 2.5 for jx, jw, jsw, _ in junctions if r.random() < 0.7]
        for _ in range(int(r.poisson((x_max - x_min) / 250))):
            crossings.append(float(r.uniform(x_min + 20, x_max - 20)))
        self.ego_lane_y = -(0.5 * lane_w) if lanes == 1 else -(float(r.choice([0.5, 1.5])) * lane_w)
        return StreetLayout(lane_w, lanes, bike, parking, sidewalk, float(r.uniform(0.1, 0.16)),
                            x_min, x_max, tuple(sorted(crossings)), tuple(junctions))

    def _in_junction(self, x: float, side: int, margin: float = 0.0) -> bool:
        """Whether x lies in the mouth of a side street on that side (widened by ``margin``)."""
        for jx, jw, jsw, jside in self.layout.junctions:
            if jside in (0, side) and abs(x - jx) < jw + jsw + margin:
                return True
        return False

    def _build_static(self) -> None:
        """Background geometry, merged into chunks of 20 m along x for culling."""
        L = self.layout
        x0, x1 = L.x_min, L.x_max
        parts: list[tuple[float, Part]] = []   # (x centre, part)

        def add(p: Part) -> None:
            parts.append((float(p.vertices[:, 0].mean()), p))

        # Ground and road surface, cut along x into 20 m tiles.
        edges = np.arange(x0, x1 + 20.0, 20.0)
        ry, ly = L.road_edge(-1), L.road_edge(1)
        for a, b in zip(edges[:-1], edges[1:]):
            add(quad([[a, -200, -0.02], [b, -200, -0.02], [b, 200, -0.02], [a, 200, -0.02]], GROUND))
            add(quad([[a, -ry, 0.0], [b, -ry, 0.0], [b, ly, 0.0], [a, ly, 0.0]], ROAD))
        # Lane markings: dashed lines between lanes, a solid centre line, zebra crossings.
        for side in (-1, 1):
            for k in range(1, L.lanes_per_side):
                y = side * k * L.lane_width
                for xs in np.arange(x0, x1, 9.0):
                    add(quad([[xs, y - 0.06, 0.004], [xs + 3, y - 0.06, 0.004], [xs + 3, y + 0.06, 0.004], [xs, y + 0.06, 0.004]], MARKING))
        for a, b in zip(edges[:-1], edges[1:]):
            add(quad([[a, -0.08, 0.004], [b, -0.08, 0.004], [b, 0.08, 0.004], [a, 0.08, 0.004]], MARKING))
        for xc in L.crossings:
            for ys in np.arange(-ry + 0.3, ly - 0.3, 1.0):
                add(quad([[xc - 2, ys, 0.004], [xc + 2, ys, 0.004], [xc + 2, ys + 0.5, 0.004], [xc - 2, ys + 0.5, 0.004]], MARKING))
        # Sidewalks (their road-facing side is the kerb), cut where a side street joins.
        for side in (-1, 1):
            edge = L.road_edge(side)
            sw = L.sidewalk[0 if side < 0 else 1]
            cuts = sorted((jx - jw, jx + jw) for jx, jw, _, js in L.junctions if js in (0, side))
            spans, start = [], x0
            for c0, c1 in cuts:
                spans.append((start, c0))
                start = c1
            spans.append((start, x1))
            for a0, b0 in spans:
                for a, b in zip(np.arange(a0, b0, 20.0), np.minimum(np.arange(a0, b0, 20.0) + 20.0, b0)):
                    if b - a > 0.05:
                        add(box((b - a, sw, L.kerb_height + 0.05), ((a + b) / 2, side * (edge + sw / 2), (L.kerb_height - 0.05) / 2), SIDEWALK))
            self._facades(add, side, edge + sw)
            self._furniture(add, side, edge, sw)
        for j in L.junctions:
            self._side_street(add, j)
        # Chunk by x.
        xs = np.array([c for c, _ in parts])
        chunk = np.floor((xs - x0) / 20.0).astype(int)
        plist = [p for _, p in parts]
        for c in np.unique(chunk):
            sel = [plist[i] for i in np.flatnonzero(chunk == c)]
            self._static_chunks.append((x0 + (c + 0.5) * 20.0, merge([(sel, 0, 0)])))

    def _building(self, add, x0: float, x1: float, y_front: float, side: int) -> None:
        """One building between x0 and x1, its front at ``y_front`` (on ``side`` of the street),
        with shop windows, balconies or pilasters now and then."""
        r = self.rng
        length = x1 - x0
        height = float(r.uniform(6, 22))
        mat = Material(float(r.uniform(0.3, 0.75)))
        depth = 12.0

        mid = (x0 + x1) / 2
        # Not quite parallel to the street: turned by up to a degree or two about its front.
        turn = rot_z(float(r.normal(0.0, 0.012)))
        pivot = np.array([mid, y_front, 0.0])

        def put(size, centre, m):
            add(box(size, centre, m).transformed(turn, pivot - turn @ pivot))

        put((length - 0.3, depth, height), (mid, side * (abs(y_front) + depth / 2), height / 2), mat)
        if r.random() < 0.4:
            # Shop windows on the ground floor.
            put((length - 0.3, 0.1, 2.8), (mid, side * (abs(y_front) - 0.05), 1.4), A.GLASS)
        if r.random() < 0.3 and height > 8:
            # Balconies along the upper floors.
            for z in np.arange(4.0, height - 2.0, 3.0):
                for bx in np.arange(x0 + 2.0, x1 - 2.0, float(r.uniform(4, 7))):
                    put((2.2, 1.0, 1.0), (bx + 1.1, side * (abs(y_front) - 0.5), z + 0.5), mat)
        elif r.random() < 0.4:
            # Pilasters: shallow vertical ribs along the front.
            for bx in np.arange(x0 + 1.0, x1 - 0.5, float(r.uniform(3, 6))):
                put((0.5, 0.35, height), (bx, side * (abs(y_front) - 0.17), height / 2), mat)

    def _facades(self, add, side: int, front: float) -> None:
        r = self.rng
        L = self.layout
        x = L.x_min
        while x < L.x_max:
            length = float(r.uniform(8, 35))
            # Stop the block at a side street's mouth.
            for jx, jw, jsw, js in L.junctions:
                if js in (0, side) and x < jx - jw - jsw < x + length:
                    length = jx - jw - jsw - x
                if js in (0, side) and jx - jw - jsw <= x < jx + jw + jsw:
                    length = -1.0
                    x = jx + jw + jsw
                    break
            if length < 0:
                continue
            if length < 3.0:
                x += length
                continue
            kind = r.random()
            if kind < 0.15:
                # A front garden or a yard: a hedge or a fence along the sidewalk, trees and a
                # house set far back.
                hedge_h = float(r.uniform(0.8, 1.8))
                if r.random() < 0.6:
                    add(box((length, 0.8, hedge_h), (x + length / 2, side * (front + 0.5), hedge_h / 2), FOLIAGE))
                else:
                    for px in np.arange(x + 0.2, x + length, 2.0):
                        add(box((0.08, 0.08, 1.2), (px, side * (front + 0.2), 0.6), POLE))
                    add(box((length, 0.04, 0.08), (x + length / 2, side * (front + 0.2), 1.1), POLE))
                back = float(r.uniform(8, 20))
                for _ in range(int(r.integers(0, 3))):
                    tx = x + float(r.uniform(1, max(length - 1, 1.5)))
                    rr = float(r.uniform(1.5, 3.5))
                    add(ellipsoid((rr, rr, rr * 1.1), (tx, side * (front + float(r.uniform(2, back - 2))), rr * 1.3), FOLIAGE))
                self._building(add, x, x + length, side * (front + back), side)
            else:
                setback = float(r.uniform(0.0, 2.0)) if r.random() < 0.5 else 0.0
                self._building(add, x, x + length, side * (front + setback), side)
            x += length

    def _side_street(self, add, junction) -> None:
        """A side street joining at x = jx: road, sidewalks, buildings along it."""
        r = self.rng
        L = self.layout
        jx, jw, jsw, jside = junction
        far = 90.0
        for side in ((-1, 1) if jside == 0 else (jside,)):
            edge = L.road_edge(side)
            sw = L.sidewalk[0 if side < 0 else 1]
            y0, y1 = side * edge, side * far
            add(quad([[jx - jw, min(y0, y1), 0.0], [jx + jw, min(y0, y1), 0.0], [jx + jw, max(y0, y1), 0.0], [jx - jw, max(y0, y1), 0.0]], ROAD))
            ya, yb = side * (edge + sw), side * far
            for sx in (-1, 1):
                xc = jx + sx * (jw + jsw / 2)
                add(box((jsw, abs(yb - ya), L.kerb_height + 0.05), (xc, (ya + yb) / 2, (L.kerb_height - 0.05) / 2), SIDEWALK))
                # Buildings along the side street, fronts facing it.
                y = edge + sw
                while y < far:
                    length = float(r.uniform(10, 30))
                    front = jw + jsw + (float(r.uniform(0, 1.5)) if r.random() < 0.4 else 0.0)
                    self._side_building(add, jx, sx, front, side, y, min(y + length, far))
                    y += length

    def _side_building(self, add, jx, sx, front, side, y0, y1) -> None:
        """A building along a side street: its front faces the side street at |x - jx| = front,
        spanning |y| from y0 to y1."""
        r = self.rng
        height = float(r.uniform(6, 20))
        depth = 12.0
        mat = Material(float(r.uniform(0.3, 0.75)))
        xc = jx + sx * (front + depth / 2)
        yc = side * (y0 + y1) / 2
        add(box((depth, y1 - y0 - 0.3, height), (xc, yc, height / 2), mat))

    def _furniture(self, add, side: int, edge: float, sw: float) -> None:
        r = self.rng
        L = self.layout
        y_kerb = side * (edge + 0.6)
        kz = L.kerb_height
        # Trees in a row near the kerb: a trunk and a crown of two or three blobs.
        if r.random() < 0.75:
            spacing = float(r.uniform(8, 16))
            for x in np.arange(L.x_min + r.uniform(0, spacing), L.x_max, spacing):
                if r.random() < 0.15 or self._in_junction(x, side, 2.0):
                    continue
                trunk_h = float(r.uniform(1.8, 3.2))
                add(cylinder(float(r.uniform(0.1, 0.22)), trunk_h, BARK, segments=8).transformed(np.eye(3), np.array([x, y_kerb, kz])))
                rx, rz = float(r.uniform(1.3, 3.0)), float(r.uniform(1.3, 2.6))
                for _ in range(int(r.integers(2, 4))):
                    off = r.normal(0, 0.35, 3) * (rx, rx, rz)
                    sc = float(r.uniform(0.6, 0.9))
                    add(ellipsoid((rx * sc, rx * sc * r.uniform(0.8, 1.2), rz * sc),
                                  (x + off[0], y_kerb + side * 0.2 + off[1], kz + trunk_h + 0.7 * rz + off[2]), FOLIAGE))
        # Street lights and signs.
        for x in np.arange(L.x_min + r.uniform(0, 30), L.x_max, float(r.uniform(22, 38))):
            if self._in_junction(x, side):
                continue
            hgt = float(r.uniform(5.5, 8.5))
            add(cylinder(0.09, hgt, POLE, segments=8).transformed(np.eye(3), np.array([x, side * (edge + 0.3), kz])))
            add(box((0.6, 1.2, 0.15), (x, side * (edge - 0.2), kz + hgt), POLE))
        for x in r.uniform(L.x_min, L.x_max, size=int((L.x_max - L.x_min) / 40)):
            if self._in_junction(x, side):
                continue
            add(cylinder(0.04, 2.4, POLE, segments=6).transformed(np.eye(3), np.array([x, side * (edge + 0.4), kz])))
            add(box((0.03, 0.6, 0.6), (x, side * (edge + 0.4), kz + 2.2), SIGN))
        # Bins, bollards, benches, bushes, parked bicycles: small things a network may take for
        # a person or a cyclist.
        for x in r.uniform(L.x_min, L.x_max, size=int((L.x_max - L.x_min) / 12)):
            if self._in_junction(x, side):
                continue
            k = r.random()
            y = side * (edge + float(r.uniform(0.3, sw - 0.4)))
            if k < 0.3:
                add(cylinder(0.1, 1.0, POLE, segments=8).transformed(np.eye(3), np.array([x, y, kz])))
            elif k < 0.55:
                add(cylinder(0.3, 1.05, Material(float(r.uniform(0.15, 0.6))), segments=10).transformed(np.eye(3), np.array([x, y, kz])))
            elif k < 0.7:
                add(box((1.8, 0.5, 0.45), (x, y, kz + 0.225), Material(0.35)))
            elif k < 0.8:
                # A parked bicycle (no rider: background), along the kerb.
                yaw = float(r.choice([0.0, np.pi]))
                for part in A.cyclist_rigid(1.75, 0.6, 1.77, 0.3, float(r.uniform(0.2, 0.7)))[:10]:
                    add(part.transformed(rot_z(yaw), np.array([x, side * (edge + 0.5), kz])))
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
            occupancy = float(r.uniform(0.35, 0.8))
            y = side * (L.road_edge(side) - p / 2)
            x = L.x_min + float(r.uniform(0, 10))
            while x < L.x_max:
                dims = A.sample_car_dims(r)
                x += dims[2] / 2
                free = not any(abs(x - c) < 6 for c in L.crossings) and not self._in_junction(x, side, 4.0)
                if r.random() < occupancy and free:
                    heading = (0.0 if side < 0 else np.pi) + float(r.normal(0, 0.03))
                    pos = [0.0, x, y + float(r.normal(0, 0.12)), 0.0]
                    self._new_actor(CAR, dims, [pos], heading, self._car_style())
                x += dims[2] / 2 + float(r.uniform(0.6, 3.0))
        # Cars parked along the side streets, and cars driving up to the junction or away.
        T = self.duration
        for jx, jw, jsw, jside in L.junctions:
            for side in ((-1, 1) if jside == 0 else (jside,)):
                edge = L.road_edge(side) + L.sidewalk[0 if side < 0 else 1]
                yy = edge + 8.0
                while yy < 80.0:
                    dims = A.sample_car_dims(r)
                    if r.random() < 0.5:
                        pos = [0.0, jx + (jw - 1.1) * float(r.choice([-1, 1])), side * (yy + dims[2] / 2), 0.0]
                        self._new_actor(CAR, dims, [pos], side * np.pi / 2 + float(r.normal(0, 0.03)), self._car_style())
                    yy += dims[2] + float(r.uniform(0.8, 4.0))
                if r.random() < 0.6:
                    # Approaching: drives towards the main street and waits at the stop line.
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
    def ego_poses(self, ts: np.ndarray) -> np.ndarray:
        """(len(ts), 4, 4) Velodyne-to-world poses at times ts (``sensor_pose`` for many times)."""
        t = np.asarray(ts, float)
        v0, dv, wv, pv = self.ego_speed, self.ego_dv, self.ego_wv, self.ego_pv
        x = v0 * t + dv / wv * (np.cos(pv) - np.cos(wv * t + pv))
        y = self.ego_lane_y + self.ego_ay * np.sin(self.ego_wy * t + self.ego_py)
        yaw = np.arctan2(self.ego_ay * self.ego_wy * np.cos(self.ego_wy * t + self.ego_py), v0 + dv * np.sin(wv * t + pv))
        T = np.tile(np.eye(4), (len(t), 1, 1))
        c, s = np.cos(yaw), np.sin(yaw)
        T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
        T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = x, y, SENSOR_HEIGHT
        return T

    def frame(self, t: float, time_of=None) -> FrameGeometry:
        """The merged geometry within ``CULL_RANGE`` of the sensor at time t, and the actors' boxes.

        ``time_of`` (rolling shutter): a function of an actor's world position at t giving the
        time at which the sensor sees it; the actor is posed (and boxed) at that time instead."""
        sx, sy, _ = self.ego_xy(t)
        groups: list[tuple[list[Part], int, int]] = []
        for xc, soup in self._static_chunks:
            if abs(xc - sx) < CULL_RANGE + 15.0:
                groups.append(soup)  # type: ignore[arg-type]
        boxes, classes, times = {}, {}, {}
        actor_groups = []
        for a in self.actors:
            pos, yaw, _ = a.state(t)
            if np.hypot(pos[0] - sx, pos[1] - sy) > CULL_RANGE:
                continue
            ta = t
            if time_of is not None:
                ta = float(time_of(pos))
                pos, yaw, _ = a.state(ta)
            rot = rot_z(yaw)
            posed = [p.transformed(rot, pos) for p in a.parts(ta)]
            actor_groups.append((posed, a.class_id, a.track_id + 1))
            boxes[a.track_id] = (pos, yaw, a.dims)
            classes[a.track_id] = a.class_id
            times[a.track_id] = ta
        static = _concat_soups(groups)
        dynamic = merge(actor_groups) if actor_groups else None
        soup = static if dynamic is None else _concat_soups([static, dynamic])
        return FrameGeometry(soup, boxes, classes, times)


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
