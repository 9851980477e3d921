"""Shapes of the road users: a car, a pedestrian (legs and arms swing with the gait) and a cyclist
(a rider whose legs follow the pedals).

Every builder returns parts in the object's local frame (origin at the bottom centre of its 3D box,
x forward, y left, z up), inside the box ``l x w x h`` that label_02 records.
"""
from __future__ import annotations

import numpy as np

from dtsbench.sim.mesh import Material, Part, box, ellipsoid, segment_cylinder, tapered_box, torus, wheel

TYRE = Material(0.05, 0.25)
GLASS = Material(0.07, 0.45)
SKIN = Material(0.45)

# Diffuse near-infrared return of car paints (black ... white): low, as KITTI's car points are
# (mean reflectance about 0.15), since glossy paint reflects mostly specularly.
CAR_PAINTS = (0.03, 0.06, 0.1, 0.15, 0.22, 0.3, 0.45)
CLOTHES = (0.08, 0.15, 0.25, 0.35, 0.5, 0.65)


def sample_car_dims(rng: np.random.Generator) -> tuple[float, float, float]:
    """(h, w, l) around KITTI's mean car (1.53 x 1.63 x 3.88 m)."""
    l = float(np.clip(rng.normal(3.9, 0.4), 3.2, 4.9))
    w = float(np.clip(rng.normal(1.63, 0.1), 1.45, 1.9))
    h = float(np.clip(rng.normal(1.52, 0.12), 1.35, 1.9))
    return h, w, l


def sample_pedestrian_dims(rng: np.random.Generator) -> tuple[float, float, float]:
    """(h, w, l) around KITTI's mean pedestrian (1.76 x 0.66 x 0.84 m); one in 12 is a child."""
    if rng.random() < 1 / 12:
        return float(rng.uniform(1.05, 1.45)), float(rng.uniform(0.42, 0.55)), float(rng.uniform(0.45, 0.7))
    h = float(np.clip(rng.normal(1.74, 0.1), 1.45, 2.0))
    w = float(np.clip(rng.normal(0.64, 0.06), 0.5, 0.8))
    l = float(np.clip(rng.normal(0.8, 0.1), 0.55, 1.05))
    return h, w, l


def sample_cyclist_dims(rng: np.random.Generator) -> tuple[float, float, float]:
    """(h, w, l) around KITTI's mean cyclist (1.74 x 0.6 x 1.76 m)."""
    h = float(np.clip(rng.normal(1.74, 0.07), 1.55, 1.95))
    w = float(np.clip(rng.normal(0.6, 0.05), 0.5, 0.75))
    l = float(np.clip(rng.normal(1.77, 0.08), 1.6, 1.95))
    return h, w, l


def car_parts(h: float, w: float, l: float, paint: float, style: float) -> list[Part]:
    """A car inside the box l x w x h (a few cm of margin, as annotated boxes have); ``style`` in
    [0, 1] runs from a long-bonnet saloon to a hatchback."""
    h, w, l = h - 0.03, w - 0.08, l - 0.1
    body_mat = Material(paint)
    r = float(np.clip(0.17 * h + 0.06, 0.29, 0.36))   # wheel radius
    clearance = 0.18
    belt = 0.55 * h + 0.05 * style * h                 # top of the lower body
    cab_len = (0.5 + 0.15 * style) * l
    cab_top = cab_len * (0.62 + 0.1 * style)
    cab_x = -0.06 * l + 0.04 * style * l
    roof_h = 0.04
    parts = [tapered_box(l, w, l - 0.12, w - 0.06, clearance, belt, body_mat),
             tapered_box(cab_len, w - 0.08, cab_top, w - 0.26, belt, h - roof_h, GLASS, x_top_shift=-0.05 * l,
                         x0=cab_x),
             box((cab_top, w - 0.26, roof_h), (cab_x - 0.05 * l, 0.0, h - roof_h / 2), body_mat)]
    axle = 0.5 * l - 0.2 * l
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            parts.append(wheel(r, 0.21, (sx * axle, sy * (w / 2 - 0.12), r), TYRE))
    return parts


def pedestrian_body(h: float, w: float, l: float, cloth_top: float) -> list[Part]:
    """The parts of a person that do not move with the gait: torso and head."""
    top = Material(cloth_top)
    hip_z, shoulder_z, hw = 0.52 * h, 0.81 * h, 0.28 * w
    return [
        tapered_box(0.22, 2 * hw * 0.8, 0.24, 2 * hw, hip_z - 0.04, shoulder_z, top),
        ellipsoid((0.1, 0.085, 0.115), (0.015, 0.0, 0.935 * h), SKIN, rings=5, segments=8),
    ]


def pedestrian_limbs(h: float, w: float, l: float, phase: float, stride: float,
                     cloth_top: float, cloth_legs: float) -> list[Part]:
    """Legs and arms, swinging in opposition with the gait phase."""
    top, legs = Material(cloth_top), Material(cloth_legs)
    hip_z, shoulder_z, hw = 0.52 * h, 0.81 * h, 0.28 * w
    swing = 0.42 * stride * np.sin(phase)
    leg_len = hip_z - 0.02
    parts: list[Part] = []
    for side, s in ((1.0, swing), (-1.0, -swing)):
        hip = np.array([0.0, side * 0.1, hip_z])
        foot = hip + leg_len * np.array([np.sin(s), 0.0, -np.cos(s)])
        parts.append(segment_cylinder(hip, foot, 0.075, legs, segments=7))
        shoulder = np.array([0.0, side * (hw + 0.035), shoulder_z - 0.02])
        a = -0.8 * s
        hand = shoulder + 0.36 * h * np.array([np.sin(a), 0.05 * side, -np.cos(a)])
        parts.append(segment_cylinder(shoulder, hand, 0.045, top, segments=6))
    return parts


def _cyclist_frame(h: float, w: float, l: float):
    s = (h - 0.03) / 1.75        # the rider scales with height; the bicycle with length
    b = (l - 0.08) / 1.77
    rw = 0.34 * b                # wheel radius
    pts = {
        "rear": np.array([-0.53 * b, 0.0, rw]),
        "front": np.array([0.53 * b, 0.0, rw]),
        "bb": np.array([-0.05 * b, 0.0, 0.3 * b]),
        "seat": np.array([-0.2 * b, 0.0, 0.86 * s]),
        "head_tube": np.array([0.36 * b, 0.0, 0.84 * s]),
        "bar": np.array([0.33 * b, 0.0, 0.98 * s]),
    }
    pts["hip"] = pts["seat"] + np.array([-0.02, 0.0, 0.06 * s])
    pts["shoulder"] = np.array([0.12 * b, 0.0, 1.42 * s])
    return s, b, rw, pts


def cyclist_rigid(h: float, w: float, l: float, cloth: float, frame_albedo: float) -> list[Part]:
    """Bicycle (two tyres, tubes, handlebar) and the rider's torso, head and arms."""
    s, b, rw, P = _cyclist_frame(h, w, l)
    frame, rider = Material(frame_albedo, 0.2), Material(cloth)
    parts = [torus(rw - 0.02, 0.025, P[k], TYRE, segments=16, tube=4) for k in ("rear", "front")]
    for a, c in (("rear", "bb"), ("bb", "seat"), ("seat", "head_tube"), ("bb", "head_tube"), ("rear", "seat"),
                 ("head_tube", "front"), ("head_tube", "bar")):
        parts.append(segment_cylinder(P[a], P[c], 0.022, frame, segments=5))
    half_bar = np.array([0.0, 0.26 * w / 0.6, 0.0])
    parts.append(segment_cylinder(P["bar"] - half_bar, P["bar"] + half_bar, 0.018, frame, segments=5))
    # Rider: hips on the saddle, torso leaning forward, arms to the bar.
    parts.append(segment_cylinder(P["hip"], P["shoulder"], 0.15 * s, rider, segments=8))
    parts.append(ellipsoid((0.1 * s, 0.085 * s, 0.115 * s), (0.22 * b, 0.0, 1.75 * s - 0.115 * s), SKIN, rings=5, segments=8))
    for side in (1.0, -1.0):
        sh = P["shoulder"] + np.array([0.0, side * 0.19 * s, -0.03])
        hand = P["bar"] + np.array([0.0, side * 0.22 * w / 0.6, 0.0])
        parts.append(segment_cylinder(sh, hand, 0.045 * s, rider, segments=6))
    return parts


def cyclist_legs(h: float, w: float, l: float, phase: float, cloth: float) -> list[Part]:
    """The rider's legs, hip to knee to pedal, the pedals on cranks at angle ``phase``."""
    s, b, rw, P = _cyclist_frame(h, w, l)
    rider = Material(cloth)
    thigh, shin = 0.44 * s, 0.46 * s
    parts: list[Part] = []
    for side, ph in ((1.0, phase), (-1.0, phase + np.pi)):
        pedal = P["bb"] + np.array([0.17 * np.cos(ph), side * 0.11, 0.17 * np.sin(ph)])
        hp = P["hip"] + np.array([0.0, side * 0.1, 0.0])
        d = pedal - hp
        dist = float(np.linalg.norm(d))
        reach = min(dist, thigh + shin - 1e-3)
        # Knee by the law of cosines, bent forward (+x) in the x-z plane.
        a = np.arccos(np.clip((thigh ** 2 + reach ** 2 - shin ** 2) / (2 * thigh * reach), -1.0, 1.0))
        u = d / max(dist, 1e-9)
        perp = np.array([-u[2], 0.0, u[0]])
        if perp[0] < 0:
            perp = -perp
        knee = hp + thigh * (np.cos(a) * u + np.sin(a) * perp)
        parts.append(segment_cylinder(hp, knee, 0.07 * s, rider, segments=6))
        parts.append(segment_cylinder(knee, pedal, 0.055 * s, rider, segments=6))
    return parts
