"""The static street, drawn from one seeded generator: its layout (lanes, parking, sidewalks, side
streets, crossings) and its background geometry (docs/simulator.md lists what stands there).

The street runs along the world x axis (y left, z up, the road at z = 0); right-hand traffic, so the
+x lanes are at y < 0. Side streets join at right angles, on one side or both.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtsbench.sim import actors as A
from dtsbench.sim.mesh import Material, Part, TriangleSoup, box, cylinder, ellipsoid, merge, quad, rot_z

ROAD = Material(0.27)
MARKING = Material(0.7)
SIDEWALK = Material(0.38)
GROUND = Material(0.35)
FOLIAGE = Material(0.42, 0.25)
BARK = Material(0.3)
POLE = Material(0.3)
SIGN = Material(0.9)


@dataclass(frozen=True)
class StreetLayout:
    """Where things are across and along the street (m). ``crossings``: x of the zebra crossings;
    ``junctions``: side streets as (x centre, road half width, sidewalk width, side: -1, 1 or 0 both)."""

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
        return self.lanes_per_side * self.lane_width + self.bike_lane + self.parking[0 if side < 0 else 1]

    def lane_y(self, side: int, k: int) -> float:
        return side * (k + 0.5) * self.lane_width


class Street:
    """A street between x_min and x_max: ``layout`` (drawn on construction), the lane the ego
    vehicle drives (``ego_lane_y``), and ``build()`` for its background geometry."""

    def __init__(self, rng: np.random.Generator, x_min: float, x_max: float, clutter: bool = False):
        self.rng = rng
        self.clutter = clutter   # sim-v4: vans, trucks, boxes, hydrants, walls (all background)
        self.layout = self._layout(x_min, x_max)

    def _layout(self, x_min: float, x_max: float) -> StreetLayout:
        r = self.rng
        lanes = int(r.choice([1, 2], p=[0.55, 0.45]))
        lane_w = float(r.uniform(3.0, 3.5))
        bike = float(r.choice([0.0, 1.5], p=[0.5, 0.5]))
        parking = tuple(float(r.choice([0.0, 2.2], p=[0.25, 0.75])) for _ in range(2))
        sidewalk = tuple(float(r.uniform(2.5, 5.5)) for _ in range(2))
        junctions = []
        x = x_min + float(r.uniform(20, 120))
        while x < x_max - 30:
            junctions.append((x, float(r.uniform(3.0, 4.5)), float(r.uniform(2.0, 3.5)), int(r.choice([-1, 0, 1]))))
            x += float(r.uniform(90, 220))
        # Zebra crossings: beside most junctions, and a few between them.
        crossings = [jx - jw - jsw - 2.5 for jx, jw, jsw, _ in junctions if r.random() < 0.7]
        crossings += [float(r.uniform(x_min + 20, x_max - 20)) for _ in range(int(r.poisson((x_max - x_min) / 250)))]
        self.ego_lane_y = -(0.5 * lane_w) if lanes == 1 else -(float(r.choice([0.5, 1.5])) * lane_w)
        return StreetLayout(lane_w, lanes, bike, parking, sidewalk, float(r.uniform(0.1, 0.16)),
                            x_min, x_max, tuple(sorted(crossings)), tuple(junctions))

    def in_junction(self, x: float, side: int, margin: float = 0.0) -> bool:
        """Whether x lies in the mouth of a side street on that side (widened by ``margin``)."""
        return any(jside in (0, side) and abs(x - jx) < jw + jsw + margin
                   for jx, jw, jsw, jside in self.layout.junctions)

    def build(self) -> list[tuple[float, TriangleSoup]]:
        """The background geometry, merged into chunks of 20 m along x (chunk centre, soup)."""
        L = self.layout
        x0, x1 = L.x_min, L.x_max
        parts: list[tuple[float, Part]] = []   # (x centre, part)

        def add(p: Part) -> None:
            parts.append((float(p.vertices[:, 0].mean()), p))

        edges = np.arange(x0, x1 + 20.0, 20.0)
        ry, ly = L.road_edge(-1), L.road_edge(1)
        for a, b in zip(edges[:-1], edges[1:]):
            add(quad([[a, -200, -0.02], [b, -200, -0.02], [b, 200, -0.02], [a, 200, -0.02]], GROUND))
            add(quad([[a, -ry, 0.0], [b, -ry, 0.0], [b, ly, 0.0], [a, ly, 0.0]], ROAD))
        for side in (-1, 1):   # markings: dashed lines between lanes, a solid centre line, zebra crossings
            for k in range(1, L.lanes_per_side):
                y = side * k * L.lane_width
                for xs in np.arange(x0, x1, 9.0):
                    add(quad([[xs, y - 0.06, 0.004], [xs + 3, y - 0.06, 0.004], [xs + 3, y + 0.06, 0.004], [xs, y + 0.06, 0.004]], MARKING))
        for a, b in zip(edges[:-1], edges[1:]):
            add(quad([[a, -0.08, 0.004], [b, -0.08, 0.004], [b, 0.08, 0.004], [a, 0.08, 0.004]], MARKING))
        for xc in L.crossings:
            for ys in np.arange(-ry + 0.3, ly - 0.3, 1.0):
                add(quad([[xc - 2, ys, 0.004], [xc + 2, ys, 0.004], [xc + 2, ys + 0.5, 0.004], [xc - 2, ys + 0.5, 0.004]], MARKING))
        for side in (-1, 1):
            edge = L.road_edge(side)
            sw = L.sidewalk[0 if side < 0 else 1]
            cuts = sorted((jx - jw, jx + jw) for jx, jw, _, js in L.junctions if js in (0, side))
            ends = [x0, *(e for cut in cuts for e in cut), x1]   # sidewalk runs: x0 to a side street, ..., one to x1
            for a0, b0 in zip(ends[0::2], ends[1::2]):
                for a, b in zip(np.arange(a0, b0, 20.0), np.minimum(np.arange(a0, b0, 20.0) + 20.0, b0)):
                    if b - a > 0.05:
                        add(box((b - a, sw, L.kerb_height + 0.05), ((a + b) / 2, side * (edge + sw / 2), (L.kerb_height - 0.05) / 2), SIDEWALK))
            self._facades(add, side, edge + sw)
            self._furniture(add, side, edge, sw)
            if self.clutter:
                self._clutter(add, side, edge, sw)
        for j in L.junctions:
            self._side_street(add, j)
        chunk = np.floor((np.array([c for c, _ in parts]) - x0) / 20.0).astype(int)
        chunks = []
        for c in np.unique(chunk):
            sel = [parts[i][1] for i in np.flatnonzero(chunk == c)]
            chunks.append((x0 + (c + 0.5) * 20.0, merge([(sel, 0, 0)])))
        return chunks

    def _building(self, add, x0: float, x1: float, y_front: float, side: int) -> None:
        """A building between x0 and x1, its front at ``y_front``, turned by a degree or so, with shop
        windows, balconies or pilasters now and then."""
        r = self.rng
        length = x1 - x0
        height = float(r.uniform(6, 22))
        mat = Material(float(r.uniform(0.3, 0.75)))
        depth = 12.0
        mid = (x0 + x1) / 2
        turn = rot_z(float(r.normal(0.0, 0.012)))
        pivot = np.array([mid, y_front, 0.0])

        def put(size, centre, m):
            add(box(size, centre, m).transformed(turn, pivot - turn @ pivot))

        put((length - 0.3, depth, height), (mid, side * (abs(y_front) + depth / 2), height / 2), mat)
        if r.random() < 0.4:   # shop windows
            put((length - 0.3, 0.1, 2.8), (mid, side * (abs(y_front) - 0.05), 1.4), A.GLASS)
        if r.random() < 0.3 and height > 8:   # balconies
            for z in np.arange(4.0, height - 2.0, 3.0):
                for bx in np.arange(x0 + 2.0, x1 - 2.0, float(r.uniform(4, 7))):
                    put((2.2, 1.0, 1.0), (bx + 1.1, side * (abs(y_front) - 0.5), z + 0.5), mat)
        elif r.random() < 0.4:   # pilasters
            for bx in np.arange(x0 + 1.0, x1 - 0.5, float(r.uniform(3, 6))):
                put((0.5, 0.35, height), (bx, side * (abs(y_front) - 0.17), height / 2), mat)
    def _facades(self, add, side: int, front: float) -> None:
        r = self.rng
        L = self.layout
        x = L.x_min
        while x < L.x_max:
            length = float(r.uniform(8, 35))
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
            if r.random() < 0.15:   # a front garden: a hedge or a fence, trees, the house set far back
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
                y = edge + sw
                while y < far:
                    length = float(r.uniform(10, 30))
                    front = jw + jsw + (float(r.uniform(0, 1.5)) if r.random() < 0.4 else 0.0)
                    self._side_building(add, jx, sx, front, side, y, min(y + length, far))
                    y += length
    def _side_building(self, add, jx, sx, front, side, y0, y1) -> None:
        """A building facing a side street at |x - jx| = front, spanning |y| from y0 to y1."""
        r = self.rng
        height = float(r.uniform(6, 20))
        depth = 12.0
        mat = Material(float(r.uniform(0.3, 0.75)))
        add(box((depth, y1 - y0 - 0.3, height), (jx + sx * (front + depth / 2), side * (y0 + y1) / 2, height / 2), mat))
    def _clutter(self, add, side: int, edge: float, sw: float) -> None:
        """Background of car and person size that KITTI does not label as car, pedestrian or cyclist:
        vans, trucks, trailers, utility boxes, hydrants, posts with a sign, shrubs, low walls."""
        r = self.rng
        L = self.layout
        kz = L.kerb_height
        wheel = Material(0.08, 0.3)
        for x in np.arange(L.x_min + r.uniform(0, 25), L.x_max, float(r.uniform(18, 35))):
            if self.in_junction(x, side, 6.0):
                continue
            kind = r.random()
            if kind < 0.45:      # a van: a tall box with a short bonnet
                length, width, height = r.uniform(4.6, 5.6), r.uniform(1.9, 2.1), r.uniform(2.0, 2.6)
            elif kind < 0.75:    # a truck or a bus
                length, width, height = r.uniform(7.0, 11.0), r.uniform(2.3, 2.55), r.uniform(2.8, 3.6)
            else:                # a trailer or a container
                length, width, height = r.uniform(3.0, 7.0), r.uniform(2.0, 2.5), r.uniform(1.2, 2.8)
            y = side * (edge + sw + width / 2 + float(r.uniform(0.3, 1.5)))
            body = Material(float(r.uniform(0.15, 0.8)))
            clear = 0.35
            add(box((length, width, height - clear), (x, y, kz + clear + (height - clear) / 2), body))
            for dx in (-0.35 * length, 0.35 * length):
                for dy in (-0.45 * width, 0.45 * width):
                    add(cylinder(0.38, 0.3, wheel, segments=10).transformed(
                        np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float), np.array([x + dx, y + dy, kz + 0.38])))
        for x in r.uniform(L.x_min, L.x_max, size=int((L.x_max - L.x_min) / 10)):
            if self.in_junction(x, side):
                continue
            k = r.random()
            y = side * (edge + float(r.uniform(0.2, sw)))
            if k < 0.25:         # a utility box
                add(box((float(r.uniform(0.5, 1.2)), float(r.uniform(0.3, 0.6)), float(r.uniform(1.0, 1.6))),
                        (x, y, kz + 0.65), Material(float(r.uniform(0.2, 0.7)))))
            elif k < 0.45:       # a hydrant
                add(cylinder(0.15, 0.75, Material(0.5), segments=8).transformed(np.eye(3), np.array([x, y, kz])))
            elif k < 0.65:       # a post with a sign at person height
                add(cylinder(0.05, 2.0, POLE, segments=6).transformed(np.eye(3), np.array([x, y, kz])))
                add(box((0.05, 0.5, 0.7), (x, y, kz + 1.5), SIGN))
            elif k < 0.85:       # a person-sized shrub
                rr = float(r.uniform(0.3, 0.5))
                add(ellipsoid((rr, rr, float(r.uniform(0.7, 1.0))), (x, y, kz + 0.9), FOLIAGE))
            else:                # a low wall along the sidewalk
                add(box((float(r.uniform(3, 12)), 0.3, float(r.uniform(0.5, 1.4))),
                        (x, side * (edge + sw - 0.15), kz + 0.5), Material(float(r.uniform(0.3, 0.6)))))

    def _furniture(self, add, side: int, edge: float, sw: float) -> None:
        r = self.rng
        L = self.layout
        y_kerb = side * (edge + 0.6)
        kz = L.kerb_height
        if r.random() < 0.75:   # a row of trees: a trunk and a crown of two or three blobs
            spacing = float(r.uniform(8, 16))
            for x in np.arange(L.x_min + r.uniform(0, spacing), L.x_max, spacing):
                if r.random() < 0.15 or self.in_junction(x, side, 2.0):
                    continue
                trunk_h = float(r.uniform(1.8, 3.2))
                add(cylinder(float(r.uniform(0.1, 0.22)), trunk_h, BARK, segments=8).transformed(np.eye(3), np.array([x, y_kerb, kz])))
                rx, rz = float(r.uniform(1.3, 3.0)), float(r.uniform(1.3, 2.6))
                for _ in range(int(r.integers(2, 4))):
                    off = r.normal(0, 0.35, 3) * (rx, rx, rz)
                    sc = float(r.uniform(0.6, 0.9))
                    add(ellipsoid((rx * sc, rx * sc * r.uniform(0.8, 1.2), rz * sc),
                                  (x + off[0], y_kerb + side * 0.2 + off[1], kz + trunk_h + 0.7 * rz + off[2]), FOLIAGE))
        for x in np.arange(L.x_min + r.uniform(0, 30), L.x_max, float(r.uniform(22, 38))):
            if self.in_junction(x, side):
                continue
            hgt = float(r.uniform(5.5, 8.5))
            add(cylinder(0.09, hgt, POLE, segments=8).transformed(np.eye(3), np.array([x, side * (edge + 0.3), kz])))
            add(box((0.6, 1.2, 0.15), (x, side * (edge - 0.2), kz + hgt), POLE))
        for x in r.uniform(L.x_min, L.x_max, size=int((L.x_max - L.x_min) / 40)):
            if self.in_junction(x, side):
                continue
            add(cylinder(0.04, 2.4, POLE, segments=6).transformed(np.eye(3), np.array([x, side * (edge + 0.4), kz])))
            add(box((0.03, 0.6, 0.6), (x, side * (edge + 0.4), kz + 2.2), SIGN))
        for x in r.uniform(L.x_min, L.x_max, size=int((L.x_max - L.x_min) / 12)):
            if self.in_junction(x, side):
                continue
            k = r.random()
            y = side * (edge + float(r.uniform(0.3, sw - 0.4)))
            if k < 0.3:
                add(cylinder(0.1, 1.0, POLE, segments=8).transformed(np.eye(3), np.array([x, y, kz])))
            elif k < 0.55:
                add(cylinder(0.3, 1.05, Material(float(r.uniform(0.15, 0.6))), segments=10).transformed(np.eye(3), np.array([x, y, kz])))
            elif k < 0.7:
                add(box((1.8, 0.5, 0.45), (x, y, kz + 0.225), Material(0.35)))
            elif k < 0.8:   # a parked bicycle (no rider: background)
                yaw = float(r.choice([0.0, np.pi]))
                for part in A.cyclist_rigid(1.75, 0.6, 1.77, 0.3, float(r.uniform(0.2, 0.7)))[:10]:
                    add(part.transformed(rot_z(yaw), np.array([x, side * (edge + 0.5), kz])))
            else:   # a bush
                rr = float(r.uniform(0.4, 0.9))
                add(ellipsoid((rr, rr, rr * 0.8), (x, side * (edge + sw - rr), kz + rr * 0.7), FOLIAGE))
