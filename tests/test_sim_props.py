"""Property tests for the simulator's maths: oxts pose round trip, KITTI box geometry, meshes."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dtsbench.sim import kitti_format as K
from dtsbench.sim.mesh import Material, apply, box, ellipsoid, merge, rot_x, rot_z, segment_cylinder
from readers_fixtures import poses_from_oxts, rot_y

angles = st.floats(-np.pi, np.pi, allow_nan=False)
small = st.floats(-0.2, 0.2, allow_nan=False)
coords = st.floats(-2000.0, 2000.0, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(angles, small, small, coords, coords, st.floats(-50, 50)), min_size=1, max_size=6), angles)
def test_poses_survive_oxts_text(poses, heading):
    Ts = []
    for yaw, pitch, roll, x, y, z in poses:
        T = np.eye(4)
        T[:3, :3] = rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)
        T[:3, 3] = (x, y, z)
        Ts.append(T)
    Ts = np.asarray(Ts)
    text = K.oxts_text(K.oxts_records(Ts, heading=heading))
    rows = np.array([[float(v) for v in ln.split()] for ln in text.splitlines()])
    assert rows.shape == (len(Ts), 30)
    back = poses_from_oxts(rows)
    want = np.linalg.inv(Ts[0]) @ Ts
    # KITTI's Tr_imu_velo is orthonormal only to ~1e-7, which bounds the agreement.
    dist = np.linalg.norm(Ts[:, :3, 3] - Ts[0, :3, 3], axis=1).max()
    assert np.abs(back[:, :3, 3] - want[:, :3, 3]).max() < 1e-6 + 2e-7 * dist
    assert np.abs(back[:, :3, :3] - want[:, :3, :3]).max() < 1e-6


@settings(max_examples=60, deadline=None)
@given(angles, st.floats(0.3, 5.0), st.floats(0.3, 3.0), st.floats(0.5, 6.0), st.floats(-30, 30), st.floats(2, 60))
def test_box_corners_and_angles(ry, h, w, l, x, z):
    loc = np.array([x, 1.6, z])
    c = K.box_corners_cam(loc, ry, (h, w, l))
    # Bottom face at the location's height, top face h above (camera y points down).
    assert np.allclose(np.sort(c[:, 1]), [loc[1] - h] * 4 + [loc[1]] * 4)
    centre = c.mean(axis=0)
    assert np.allclose(centre, loc - [0, h / 2, 0])
    # Edge lengths: l along the heading (cos ry, 0, -sin ry), w across.
    assert np.isclose(np.linalg.norm(c[0] - c[3]), l) and np.isclose(np.linalg.norm(c[0] - c[1]), w)
    heading = (c[0] - c[3]) / l
    assert np.allclose(heading, [np.cos(ry), 0, -np.sin(ry)])
    a = K.wrap_angle(ry - np.arctan2(x, z))
    assert -np.pi <= a < np.pi


@settings(max_examples=40, deadline=None)
@given(angles, st.floats(-50, 50), st.floats(-50, 50))
def test_box_to_camera_inverts_the_calibration(yaw, x, y):
    T = np.eye(4)
    loc, ry = K.box_to_camera(np.array([x, y, -1.73]), yaw, T)
    back = np.linalg.inv(K.velo_to_cam_rect()) @ np.append(loc, 1.0)
    assert np.allclose(back[:3], [x, y, -1.73])
    # A box heading along velodyne +x is rotation_y = -pi/2 (KITTI's convention), up to the
    # calibration's small rotation.
    assert abs(K.wrap_angle(ry - (-yaw - np.pi / 2))) < 0.02


@settings(max_examples=40, deadline=None)
@given(st.tuples(coords, coords, coords), st.tuples(coords, coords, coords), st.floats(0.01, 2.0))
def test_segment_cylinder_spans_its_end_points(p0, p1, r):
    p0, p1 = np.array(p0) / 100, np.array(p1) / 100
    if np.linalg.norm(p1 - p0) < 1e-3:
        return
    part = segment_cylinder(p0, p1, r, Material(0.5))
    d = (p1 - p0) / np.linalg.norm(p1 - p0)
    along = (part.vertices - p0) @ d
    assert np.isclose(along.min(), 0, atol=1e-9) and np.isclose(along.max(), np.linalg.norm(p1 - p0))
    radial = np.linalg.norm((part.vertices - p0) - along[:, None] * d, axis=1)
    assert radial.max() <= r * (1 + 1e-9)


def test_merge_keeps_per_triangle_owners():
    a = box((1, 1, 1), (0, 0, 0), Material(0.1, 0.2))
    b = ellipsoid((1, 2, 3), (5, 0, 0), Material(0.7))
    soup = merge([([a], 0, 0), ([b, a], 2, 7)])
    n_a, n_b = len(a.triangles), len(b.triangles)
    assert len(soup.triangles) == 2 * n_a + n_b
    assert soup.triangles.max() < len(soup.vertices)
    assert list(np.unique(soup.tri_class)) == [0, 2]
    assert np.all(soup.tri_instance[n_a:] == 7) and np.all(soup.tri_albedo[n_a:n_a + n_b] == 0.7)
    assert np.all(soup.tri_dropout[:n_a] == 0.2)


@given(st.lists(st.floats(-100, 100), min_size=12, max_size=12), st.lists(st.floats(-100, 100), min_size=3, max_size=3))
def test_apply_matches_matrix_product(m, p):
    M = np.array(m).reshape(3, 4)
    pts = np.array([p, p])
    assert np.allclose(apply(M, pts), pts @ M[:, :3].T + M[:, 3])
