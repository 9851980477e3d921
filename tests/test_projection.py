"""Range projection: field of view, ownership by the nearest point, and the way back to points."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dtsbench.projection import VIEWS, View, get_view, pixel_coordinates, project

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"

coord = st.floats(-80.0, 80.0, allow_nan=False, allow_infinity=False, width=32)
point_arrays = st.integers(1, 300).flatmap(
    lambda n: arrays(np.float32, (n, 4), elements=coord)
)
views = st.sampled_from(
    list(VIEWS.values())
    + [View(4, 8, 10.0, -10.0, 360.0, "tiny-full"), View(3, 5, 5.0, -30.0, 60.0, "tiny-front")]
)


def test_views_of_the_paper():
    assert VIEWS["squeezeseg"].shape == (64, 512) and VIEWS["squeezeseg"].hfov_deg == 90
    assert VIEWS["kitti-tracking"].shape == (64, 324) and VIEWS["kitti-tracking"].hfov_deg == 90
    assert VIEWS["full"].shape == (64, 2048) and VIEWS["full"].hfov_deg == 360
    for v in VIEWS.values():
        assert (v.fov_up_deg, v.fov_down_deg) == (3.0, -25.0)
    with pytest.raises(ValueError):
        get_view("nope")


def test_known_directions_land_on_known_pixels():
    v = View(64, 2048, 3.0, -25.0, 360.0)
    pts = np.array(
        [
            [10, 0, 0, 1],     # straight ahead: middle column, row at pitch 0
            [0, 10, 0, 1],     # left (+y): a quarter of the way in
            [0, -10, 0, 1],    # right: three quarters
            [-10, 0, 0.0, 1],  # behind: wraps to column 0
        ],
        dtype=np.float32,
    )
    p = project(pts, v)
    assert p.in_view.all()
    assert list(p.cols) == [1024, 512, 1536, 0]
    assert set(p.rows) == {int(np.floor(3 / 28 * 64))}
    front = project(pts, View(64, 512, 3.0, -25.0, 90.0))
    assert list(front.in_view) == [True, False, False, False]
    assert front.cols[0] == 256 and list(front.cols[1:]) == [-1, -1, -1]
    assert list(front.rows[1:]) == [-1, -1, -1]


def test_outside_vertical_fov_and_zero_range_are_not_in_view():
    pts = np.array(
        [[10, 0, 5, 0], [10, 0, -8, 0], [0, 0, 0, 0], [np.nan, 1, 1, 0], [np.inf, 0, 0, 0]],
        dtype=np.float32,
    )
    p = project(pts, "full")
    assert not p.in_view.any()
    assert (p.rows == -1).all() and (p.cols == -1).all()
    assert not p.mask.any() and (p.owner == -1).all()


def test_three_column_points_get_zero_intensity():
    p = project(np.array([[10, 1, 0]], dtype=np.float32), "full")
    r, c = p.rows[0], p.cols[0]
    assert p.image[r, c, 3] == 0.0
    assert p.image[r, c, 4] == pytest.approx(np.sqrt(101), rel=1e-6)


@settings(max_examples=60, deadline=None)
@given(point_arrays, views)
def test_every_point_is_inside_the_image_or_reported_outside(pts, view):
    p = project(pts, view)
    rows, cols, in_view = pixel_coordinates(pts, view)
    assert np.array_equal(rows, p.rows) and np.array_equal(cols, p.cols) and np.array_equal(in_view, p.in_view)
    rng = np.linalg.norm(pts[:, :3].astype(np.float64), axis=1)
    inside = p.in_view
    assert not inside[rng == 0].any()
    assert ((p.rows[inside] >= 0) & (p.rows[inside] < view.height)).all()
    assert ((p.cols[inside] >= 0) & (p.cols[inside] < view.width)).all()
    assert (p.rows[~inside] == -1).all() and (p.cols[~inside] == -1).all()
    # Every in-view point's pixel is filled; no pixel is filled without an in-view point.
    assert p.mask[p.rows[inside], p.cols[inside]].all()
    assert p.mask.sum() == len(set(zip(p.rows[inside].tolist(), p.cols[inside].tolist())))
    # A point in a front view lies within the horizontal field of view.
    if view.hfov_deg < 360:
        yaw = np.degrees(np.arctan2(pts[inside, 1], pts[inside, 0]))
        assert (np.abs(yaw) <= view.hfov_deg / 2 + 1e-3).all()


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(1.0, 60.0, width=32), min_size=2, max_size=6, unique=True),
    st.floats(0.0, 1.0),
    st.floats(0.0, 1.0),
    views,
)
def test_nearest_point_sharing_a_pixel_wins(dists, fr, fc, view):
    # Points along one ray through a pixel centre share that pixel; the nearest owns it.
    row = int(fr * (view.height - 1))
    col = int(fc * (view.width - 1))
    pitch = np.radians(view.fov_up_deg - (row + 0.5) / view.height * (view.fov_up_deg - view.fov_down_deg))
    yaw = np.radians((0.5 - (col + 0.5) / view.width) * view.hfov_deg)
    direction = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    d = np.asarray(dists, dtype=np.float32)
    pts = np.zeros((len(d), 4), dtype=np.float32)
    pts[:, :3] = d[:, None] * direction
    pts[:, 3] = np.arange(len(d)) / 10
    p = project(pts, view)
    assert p.in_view.all()
    assert set(p.rows.tolist()) == {row} and set(p.cols.tolist()) == {col}
    nearest = int(np.argmin(d))
    assert p.owner[row, col] == nearest
    assert p.image[row, col, 3] == pts[nearest, 3]
    assert p.mask.sum() == 1


@settings(max_examples=60, deadline=None)
@given(point_arrays, views)
def test_points_image_points_returns_owner_values_exactly(pts, view):
    p = project(pts, view)
    back = p.gather(p.image, fill=np.nan)
    owners = p.owner[p.mask]
    # The owning point reads back exactly its own x, y, z, intensity.
    assert np.array_equal(back[owners, :4], pts[owners, :4])
    # Every in-view point reads its pixel's owner; the owner is no farther than it.
    inside = p.in_view
    own = p.owner[p.rows[inside], p.cols[inside]]
    assert (own >= 0).all()
    r = p.image[..., 4]
    rng = np.sqrt((pts[:, :3] ** 2).sum(axis=1, dtype=np.float32))
    assert (r[p.rows[inside], p.cols[inside]] <= rng[inside] * (1 + 1e-6)).all()
    assert np.isnan(back[~inside]).all()
    # scatter is gather's inverse on the owners.
    ids = np.arange(len(pts))
    img = p.scatter(ids, fill=-1)
    assert np.array_equal(img, p.owner)


def test_gather_checks_the_shape():
    p = project(np.ones((3, 4), dtype=np.float32), "squeezeseg")
    with pytest.raises(ValueError):
        p.gather(np.zeros((64, 513)))


def test_real_scan_full_view_keeps_nearly_all_points():
    path = DATA / "semantickitti" / "sequences" / "00" / "velodyne" / "000000.bin"
    if not path.exists():
        pytest.skip("shared data not present")
    pts = np.fromfile(path, dtype=np.float32).reshape(-1, 4)
    p = project(pts, "full")
    assert p.in_view.mean() > 0.99
    assert p.mask.mean() > 0.6
    front = project(pts, "squeezeseg")
    # The front 90 degrees hold roughly a quarter of a scan.
    assert 0.1 < front.in_view.mean() < 0.4


@settings(max_examples=30, deadline=None)
@given(point_arrays, views)
def test_owners_match_a_brute_force_search(pts, view):
    # Duplicate some points so that ties (equal range in one pixel) occur: the lowest index wins.
    pts = np.concatenate([pts, pts[: len(pts) // 3]])
    p = project(pts, view)
    rng = np.sqrt((pts[:, :3] ** 2).sum(axis=1, dtype=np.float32))
    inside = np.flatnonzero(p.in_view)
    want = {}
    for i in inside.tolist():
        key = (int(p.rows[i]), int(p.cols[i]))
        if key not in want or (rng[i], i) < (rng[want[key]], want[key]):
            want[key] = i
    got = {(int(r), int(c)): int(p.owner[r, c]) for r, c in zip(*np.nonzero(p.mask))}
    assert got == want
    assert p.image.transpose(2, 0, 1).flags["C_CONTIGUOUS"]
