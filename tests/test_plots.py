"""Figures: each writes a non-empty PNG of the expected size, with the class and error colours."""
from __future__ import annotations

import struct

import numpy as np
import pytest

from dtsbench.outputs import charts, plots
from dtsbench.labels import IGNORE, OBJECT_COLORS, OBJECTS


def png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    w, h = struct.unpack(">II", data[16:24])
    return w, h


def pixels(path) -> np.ndarray:
    import matplotlib.image as mpimg

    return mpimg.imread(str(path))[..., :3]


def count_colour(img: np.ndarray, rgb, tol=0.02) -> int:
    return int(np.all(np.abs(img - np.asarray(rgb)) < tol, axis=-1).sum())


def scene(n_scans=3, seed=0):
    """A wall 12 m ahead and a car-shaped block in front of it, in the front view."""
    rng = np.random.default_rng(seed)
    pts, gts = [], []
    for t in range(n_scans):
        wall = np.c_[np.full(3000, 12.0), rng.uniform(-9, 9, 3000), rng.uniform(-1.7, 0.4, 3000)]
        car = np.c_[rng.uniform(6, 7, 800), rng.uniform(-1 + 0.2 * t, 1 + 0.2 * t, 800), rng.uniform(-1.7, -0.3, 800)]
        ped = np.c_[np.full(200, 8.0), rng.uniform(3, 3.5, 200), rng.uniform(-1.7, 0.1, 200)]
        xyz = np.vstack([wall, car, ped])
        p = np.c_[xyz, rng.random(len(xyz))].astype(np.float32)
        g = np.r_[np.zeros(3000), np.ones(800), np.full(200, 2)].astype(np.int64)
        g[:50] = IGNORE
        pts.append(p)
        gts.append(g)
    return pts, gts


def test_strip_size_colours_and_errors(tmp_path):
    pts, gts = scene()
    good = [np.where(g < 0, 0, g) for g in gts]
    bad = [g.copy() for g in good]
    for b in bad:
        b[3000:3400] = 0  # half the car missed
    out = plots.figure_strip(pts, gts, {"segmenter": bad, "fused": good}, tmp_path / "s.png",
                             frames=[5, 6, 7], title="strip")
    w, h = png_size(out)
    assert out.stat().st_size > 5_000
    # one row per scan, one column per labelling, each panel cropped to the scored window
    r0, r1, c0, c1 = plots.scored_window(pts, gts, "kitti-tracking")
    assert 0 < r1 - r0 < 64 and 0 < c1 - c0 < 324  # the wall and the objects fill only part of the view
    pw, ph = (c1 - c0) * 2.0 / 100, (r1 - r0) * 1.6 * 2.0 / 100
    assert (w, h) == (round((0.9 + 3 * (pw + 0.12) - 0.12 + 0.1) * 100),
                      round((0.45 + 0.35 + 3 * (ph + 0.3) + 0.45) * 100))
    full = plots.figure_strip(pts, gts, {"segmenter": bad, "fused": good}, tmp_path / "full.png", crop=False)
    assert png_size(full)[0] == round((0.9 + 3 * (3.24 * 2 + 0.12) - 0.12 + 0.1) * 100)
    img = pixels(out)
    assert count_colour(img, OBJECT_COLORS["car"]) > 500
    assert count_colour(img, OBJECT_COLORS["pedestrian"]) > 50
    red_bad = count_colour(img, plots.WRONG)
    same = plots.figure_strip(pts, gts, {"segmenter": good, "fused": good}, tmp_path / "t.png")
    red_good = count_colour(pixels(same), plots.WRONG)
    assert red_bad > red_good + 300  # the missed car shows in red
    # one more scan adds a row of panels
    pts4, gts4 = scene(4)
    three = plots.figure_strip(pts, gts, {"fused": gts}, tmp_path / "v.png")
    taller = plots.figure_strip(pts4, gts4, {"fused": gts4}, tmp_path / "u.png")
    r0, r1, _, _ = plots.scored_window(pts4, gts4, "kitti-tracking")
    assert png_size(taller)[1] - png_size(three)[1] == pytest.approx((r1 - r0) * 1.6 * 2.0 + 30, abs=4)


def test_strip_crops_to_the_scored_field_of_view(tmp_path):
    """Points ignored by the ground truth (outside the camera image) are cut away: the panels
    show the scored window, and nothing is cropped when nothing is scored."""
    pts, gts = scene(1)
    far_left = np.c_[np.full(500, 10.0), np.linspace(6, 9.5, 500), np.zeros(500), np.zeros(500)].astype(np.float32)
    p = np.vstack([pts[0], far_left])
    g = np.r_[gts[0], np.full(500, IGNORE)]
    assert plots.scored_window([p], [g], "kitti-tracking") == plots.scored_window(pts, gts, "kitti-tracking")
    assert plots.scored_window([p], [None], "kitti-tracking") == (0, 64, 0, 324)
    assert plots.scored_window([p], [np.full(len(p), IGNORE)], "kitti-tracking") == (0, 64, 0, 324)


def test_bev_and_its_extent(tmp_path):
    pts, gts = scene(1)
    pred = np.where(gts[0] < 0, 0, gts[0])
    pred[3000:3100] = 3
    out = plots.figure_bev(pts[0], gts[0], pred, tmp_path / "b.png", title="bev")
    w, h = png_size(out)
    assert h == 550 and 800 < w < 2200 and out.stat().st_size > 5_000
    img = pixels(out)
    assert count_colour(img, OBJECT_COLORS["cyclist"], tol=0.06) > 0
    assert count_colour(img, plots.WRONG, tol=0.06) > 0
    two = plots.figure_bev(pts[0], None, pred, tmp_path / "c.png")  # no ground truth: one panel
    assert png_size(two)[0] < w


def test_bars_with_gain_and_streaming(tmp_path):
    recs = []
    for s, (a, b) in {"0000": (0.5, 0.6), "0001": (0.4, 0.38), "all": (0.45, 0.5)}.items():
        recs.append(dict(sequence=s, fuser="none", miou=a, flip_rate=0.04, stream_miou=a - 0.1))
        recs.append(dict(sequence=s, fuser="bayes", miou=b, flip_rate=0.01, stream_miou=None))
    out = charts.figure_bars(recs, tmp_path / "bars.png", stream_key="stream_miou")
    w, h = png_size(out)
    assert h == 640 and w >= 600 and out.stat().st_size > 5_000
    img = pixels(out)
    assert count_colour(img, (0x6a / 255, 0x3d / 255, 0x9a / 255)) > 100  # the bayes bars
    with pytest.raises(ValueError):
        charts.figure_bars([], tmp_path / "x.png")


def test_colour_index_rules():
    c = len(OBJECTS)
    gt = np.array([0, 1, 2, IGNORE, 3])
    pred = np.array([0, 2, 2, 1, -2])
    assert plots.point_color_index(gt, None, OBJECTS, errors=False).tolist() == [0, 1, 2, c + 1, 3]
    assert plots.point_color_index(pred, gt, OBJECTS, errors=True).tolist() == [0, c, 2, c + 1, c]
    pal = plots.class_palette(OBJECTS)
    assert tuple(pal[1]) == OBJECT_COLORS["car"]


def test_writes_are_atomic_and_leave_no_temp_files(tmp_path):
    pts, gts = scene(1)
    plots.figure_strip(pts, gts, {}, tmp_path / "only_gt.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["only_gt.png"]
