"""Sim-to-real: the measured HDL-64E (rings, laser fit), sim-v4's sensor, sensor augmentation,
and pseudo-labels from the teacher on real unlabelled scans."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dtsbench.labels import IGNORE
from dtsbench.sim.hdl64e import ELEVATIONS_DEG, HEIGHTS_M, reflectance

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
RAW = SHARED / "kitti-raw-2011_09_26-unlabelled"
SK = SHARED / "semantickitti"


def rings(points: np.ndarray) -> np.ndarray:
    """(N,) ring (laser) index of each point of a KITTI-ordered scan (its 64 lasers one after another, each
    sweeping from straight ahead): a new ring starts where the azimuth turns from negative to non-negative."""
    az = np.arctan2(points[:, 1], points[:, 0])
    start = np.zeros(len(points), np.int64)
    start[1:] = (az[1:] >= 0) & (az[:-1] < 0)
    return np.cumsum(start)


def fit_lasers(points: np.ndarray, min_distance: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Per ring: elevation (deg) and origin height (m) from z = d tan(e) + h, least squares (NaN for
    rings with fewer than 10 points)."""
    ring = rings(points)
    d = np.hypot(points[:, 0], points[:, 1]).astype(np.float64)
    z = points[:, 2].astype(np.float64)
    use = d > min_distance
    ring, d, z = ring[use], d[use], z[use]
    n = int(ring.max()) + 1 if len(ring) else 0
    cnt = np.bincount(ring, minlength=n).astype(np.float64)
    sd, sz = np.bincount(ring, d, n), np.bincount(ring, z, n)
    sdd, sdz = np.bincount(ring, d * d, n), np.bincount(ring, d * z, n)
    det = cnt * sdd - sd * sd
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = (cnt * sdz - sd * sz) / det
        h = (sz - slope * sd) / cnt
    bad = cnt < 10
    slope[bad], h[bad] = np.nan, np.nan
    return np.degrees(np.arctan(slope)), h


def _raw_scan(i: int = 0) -> np.ndarray:
    return np.fromfile(RAW / "velodyne_points" / "data" / f"{i:010d}.bin", np.float32).reshape(-1, 4)


@pytest.mark.skipif(not RAW.exists(), reason="needs ../shared/data")
def test_a_real_kitti_scan_has_64_rings_and_the_measured_lasers():
    p = _raw_scan(0)
    r = rings(p)
    assert r.max() + 1 == 64
    el, h = fit_lasers(p)
    # the tables are medians over several scans; one scan agrees to a few hundredths
    assert np.nanmax(np.abs(el - np.asarray(ELEVATIONS_DEG))) < 0.1
    assert np.nanmax(np.abs(h - np.asarray(HEIGHTS_M))) < 0.03


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.floats(-24.0, 2.0), st.floats(-0.3, 0.3)), min_size=2, max_size=8),
       st.integers(0, 2**31 - 1))
def test_fit_lasers_recovers_cones(lasers, seed):
    """Points on cones z = d tan(e) + h, stored ring after ring with azimuth from 0 around: the
    ring split and the per-ring line fit give back every laser's e and h."""
    rng = np.random.default_rng(seed)
    pts = []
    for e, h in lasers:
        az = np.sort(rng.uniform(0, 2 * np.pi, 300))
        az = np.where(az > np.pi, az - 2 * np.pi, az)    # 0 .. pi, then -pi .. 0, as stored
        az = np.concatenate([az[az >= 0], az[az < 0]])
        d = rng.uniform(4.0, 40.0, len(az))
        pts.append(np.stack([d * np.cos(az), d * np.sin(az), d * np.tan(np.radians(e)) + h,
                             np.zeros_like(d)], 1))
    p = np.concatenate(pts).astype(np.float64)
    assert rings(p).max() + 1 == len(lasers)
    el, hh = fit_lasers(p)
    assert np.allclose(el, [e for e, _ in lasers], atol=1e-6)
    assert np.allclose(hh, [h for _, h in lasers], atol=1e-6)


def test_reflectance_map_is_monotone_and_in_range():
    x = np.linspace(0, 1, 1001)
    y = reflectance(x)
    assert (np.diff(y) >= 0).all() and y.min() >= 0 and y.max() <= 1


def test_sim_v4_fills_the_rows_a_single_origin_leaves_empty():
    """With one origin and evenly spread elevations the rows alias with the laser spacing (whole
    rows empty); KITTI's measured elevations and origin heights leave no row empty between the
    top laser and the road, as in a real scan."""
    from dtsbench.projection import get_view, project
    from dtsbench.sim.writer import SequenceSimulator, sequence_seed

    v = get_view("kitti-tracking")
    fill = {}
    for ver in (3, 4):
        fr = SequenceSimulator(sequence_seed(5, 0), frames=1, sim_version=ver).frame(0)
        fill[ver] = project(fr.points, v).mask.mean(axis=1)
        assert 90_000 <= len(fr.points) <= 135_000
    inside = slice(2, 60)     # rows between the top laser and the lowest ones (which see the road)
    assert (fill[3][inside] < 0.05).sum() >= 4
    assert (fill[4][inside] < 0.05).sum() == 0


def test_exact_hits_agree_with_embree():
    """Distances recomputed in float64 from the hit triangle equal Embree's float32 ones."""
    import open3d as o3d

    from dtsbench.sim.sensor import exact_hits

    rng = np.random.default_rng(0)
    verts = rng.uniform(-10, 10, (300, 3)).astype(np.float32)
    verts[:, 0] += 30.0
    tris = np.arange(300, dtype=np.uint32).reshape(-1, 3)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))
    d = rng.normal(size=(5000, 3))
    d[:, 0] = np.abs(d[:, 0]) * 3
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.zeros_like(d)
    hit = scene.cast_rays(o3d.core.Tensor(np.concatenate([o, d], 1).astype(np.float32)))
    t32 = hit["t_hit"].numpy()
    t64, n = exact_hits(verts, tris, hit["primitive_ids"].numpy(), o, d, t32)
    ok = np.isfinite(t32)
    assert ok.sum() > 100
    assert np.allclose(t64[ok], t32[ok], rtol=1e-5, atol=1e-5)
    assert np.isinf(t64[~ok]).all()
    assert np.allclose(np.linalg.norm(n[ok], axis=1), 1.0)


def test_augment_drops_pixels_to_empty_and_unscored_and_keeps_the_rest_aligned():
    from dtsbench.training.data import augment

    rng = np.random.default_rng(1)
    h, w = 32, 64
    img = np.zeros((h, w, 5), np.float32)
    r = rng.uniform(3, 50, (h, w)).astype(np.float32)
    img[..., 0], img[..., 4], img[..., 3] = r, r, rng.uniform(0, 1, (h, w))
    img[5, 5] = 0.0                                  # an empty pixel
    lab = rng.integers(0, 4, (h, w)).astype(np.int8)
    lab[5, 5] = IGNORE
    before = img.copy()
    out, olab = augment(img, lab, np.random.default_rng(2))
    assert np.array_equal(img, before)               # no change in place
    empty = out[..., 4] == 0
    assert empty[5, 5] and (olab[empty] == IGNORE).all() and (out[empty] == 0).all()
    kept = ~empty
    assert kept.mean() > 0.5
    assert np.array_equal(olab[kept], lab[kept])
    assert (out[kept, 3] >= 0).all() and (out[kept, 3] <= 1).all()
    assert np.allclose(out[kept, 4], r[kept], atol=0.2)      # range noise of a few cm
    again, _ = augment(img, lab, np.random.default_rng(2))
    assert np.array_equal(again, out)                # one seed, one result


def test_pseudo_labelled_items_take_their_share_of_an_epoch():
    from dtsbench.training.config import TrainConfig
    from dtsbench.training.data import Batcher, Examples

    def ex(n, tag):
        return Examples(np.zeros((n, 4, 8, 5), np.float32), np.zeros((n, 4, 8), np.int8), [(tag, i) for i in range(n)])

    cfg = TrainConfig(real_share=0.25)
    b = Batcher(ex(300, "sim"), {"mean": [0.0] * 5, "std": [1.0] * 5}, cfg, np.random.default_rng(0),
                pseudo=ex(7, "real"))
    order = b.epoch_order()
    assert sorted(set(order[order < 300].tolist())) == list(range(300))   # every labelled item once
    assert (order >= 300).mean() == pytest.approx(0.25, abs=0.01)
    assert order.max() < 307


@pytest.mark.slow
@pytest.mark.skipif(not SK.exists(), reason="needs ../shared/data")
def test_teacher_labels_only_the_unlabelled_real_scans():
    from dtsbench.training.pseudo_labels import teacher_frames

    got = list(teacher_frames(SK, teacher="projection", fuser="bayes"))
    # SemanticKITTI 00 in ../shared/data: frames 0-2 have ground truth, 3-9 do not
    assert [f.origin[1] for f in got] == list(range(3, 10))
    for f in got:
        assert f.labels.shape == (len(f.points),) and f.labels.dtype == np.int8
        assert set(np.unique(f.labels)) <= {IGNORE, 0, 1, 2, 3}
        assert (f.labels[f.confidence < 0.6] == IGNORE).all()
        assert (f.labels == 1).sum() > 1000          # a street full of parked cars


def test_rotate_yaw_turns_about_z():
    from dtsbench.training.pseudo_labels import rotate_yaw

    p = np.random.default_rng(0).normal(size=(100, 4)).astype(np.float32)
    q = rotate_yaw(p, 90.0)
    assert np.allclose(q[:, 0], -p[:, 1], atol=1e-6) and np.allclose(q[:, 1], p[:, 0], atol=1e-6)
    assert np.array_equal(q[:, 2:], p[:, 2:])


@pytest.mark.slow
@pytest.mark.skipif(not SK.exists(), reason="needs ../shared/data")
def test_shipped_weights_beat_the_training_free_baseline_on_the_labelled_real_frames(tmp_path):
    """Issue 16's check, as a user runs it: `dtsbench evaluate --data SK --segmenter dblidarnet
    --fuser none` (the shipped weights) against the projection baseline on the 3 labelled frames.
    Those are frames 0-2 (3-9 have no ground truth): ``--max-frames 3`` scores the same frames with
    the same confusion as the whole sequence (with ``--fuser none`` a frame's labels do not depend on
    the frames after it) and skips segmenting 7 frames nothing is scored on."""
    import json

    from dtsbench.cli import main

    got = {}
    for seg in ("dblidarnet", "projection"):
        out = tmp_path / seg
        assert main(["evaluate", "--data", str(SK), "--segmenter", seg, "--fuser", "none", "--workers", "1",
                     "--max-frames", "3", "--out", str(out), "--no-progress"]) == 0
        total = json.loads((out / "results.json").read_text())["totals"][0]
        assert total["scored_scans"] == 3, total["scored_scans"]     # every labelled frame of SK
        got[seg] = total["iou"]
    dbl, proj = got["dblidarnet"], got["projection"]
    assert dbl["car"] >= 0.70 and dbl["car"] >= proj["car"], got
    assert dbl["cyclist"] > 0 and dbl["background"] >= 0.97, got
