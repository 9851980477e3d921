"""The projection baseline: a synthetic ray-cast scene, output contract, real SemanticKITTI IoU."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dtsbench.errors import PluginError
from dtsbench.labels import OBJECTS
from dtsbench.scan import Scan
from dtsbench.segmenters.projection.baseline import ProjectionSegmenter, soft_box

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
SEMANTICKITTI = DATA / "semantickitti"

SENSOR_HEIGHT = 1.73
CAR_BOX = ((8.0, 2.0, -SENSOR_HEIGHT), (12.4, 3.8, -SENSOR_HEIGHT + 1.5))  # 4.4 x 1.8 x 1.5 m
PED_CENTRE, PED_RADIUS, PED_HEIGHT = (6.0, -3.0), 0.25, 1.75


def _ray_cast_scene() -> tuple[np.ndarray, np.ndarray]:
    """An HDL-64-like sweep (64 lasers, 2048 azimuths) of ground + box car + cylinder pedestrian.

    Returns (N, 4) points and (N,) OBJECTS labels (0 ground, 1 car, 2 pedestrian). Every hit is
    computed analytically (ray-plane, ray-box slabs, ray-cylinder), nearest hit wins.
    """
    elev = np.radians(np.linspace(2.0, -24.8, 64))
    azim = np.radians(np.arange(2048) * 360.0 / 2048 - 180.0 + 0.05)
    el, az = np.meshgrid(elev, azim, indexing="ij")
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
    inf = np.full(len(d), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        # Ground plane z = -h.
        t_ground = np.where(d[:, 2] < 0, -SENSOR_HEIGHT / d[:, 2], inf)
        t_ground = np.where(t_ground < 70.0, t_ground, inf)
        # Axis-aligned box (slab method).
        lo, hi = np.array(CAR_BOX[0]), np.array(CAR_BOX[1])
        t1, t2 = lo / d, hi / d
        t_near = np.nanmax(np.minimum(t1, t2), axis=1)
        t_far = np.nanmin(np.maximum(t1, t2), axis=1)
        t_box = np.where((t_near <= t_far) & (t_near > 0), t_near, inf)
        # Vertical cylinder, side only.
        cx, cy = PED_CENTRE
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = -2 * (d[:, 0] * cx + d[:, 1] * cy)
        c = cx**2 + cy**2 - PED_RADIUS**2
        disc = b * b - 4 * a * c
        t_cyl = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
        z_cyl = t_cyl * d[:, 2]
        ok = (disc >= 0) & (t_cyl > 0) & (z_cyl >= -SENSOR_HEIGHT) & (z_cyl <= -SENSOR_HEIGHT + PED_HEIGHT)
        t_cyl = np.where(ok, t_cyl, inf)
    t_all = np.stack([t_ground, t_box, t_cyl], 1)
    which = np.argmin(t_all, axis=1)
    t = t_all[np.arange(len(d)), which]
    hit = np.isfinite(t)
    rng = np.random.default_rng(0)
    xyz = d[hit] * t[hit, None] + rng.normal(0, 0.01, (hit.sum(), 3))
    pts = np.concatenate([xyz, np.full((hit.sum(), 1), 0.3)], 1).astype(np.float32)
    return pts, which[hit].astype(np.int64)


@pytest.fixture(scope="module")
def scene():
    return _ray_cast_scene()


@pytest.fixture(scope="module")
def segmenter():
    return ProjectionSegmenter()


def test_priors_decide_the_class(scene):
    pts, truth = scene
    priors = {name: dict(length=[0.3, 1.0], width=[0, 0.8], top=[1, 2], bottom=[-0.5, 0.5])
              for name in OBJECTS.names[1:]}
    priors["car"] = dict(length=[40, 50], width=[0, 1], top=[10, 20], bottom=[-1, 1])
    pred = ProjectionSegmenter(priors=priors).predict(Scan(pts)).argmax(1)
    assert (pred[truth == 1] == 1).mean() < 0.05


def test_synthetic_scene_classes(scene, segmenter):
    pts, truth = scene
    assert (truth == 1).sum() > 500 and (truth == 2).sum() > 100
    pred = segmenter.predict(Scan(pts)).argmax(1)
    car, ped, ground = truth == 1, truth == 2, truth == 0
    assert (pred[car] == 1).mean() > 0.9
    assert (pred[ped] == 2).mean() > 0.9
    assert (pred[ground] == 0).mean() > 0.99


def test_output_contract(scene, segmenter):
    pts, _ = scene
    probs = segmenter.predict(Scan(pts))
    assert probs.shape == (len(pts), 4) and probs.dtype == np.float32
    assert np.allclose(probs.sum(1), 1.0, atol=1e-5)
    assert probs.min() >= 0.0
    # Soft scores: objects are not one-hot.
    assert probs[:, 1].max() < 1.0
    assert segmenter.classes is OBJECTS and segmenter.name == "projection"


def test_empty_scan(segmenter):
    probs = segmenter.predict(Scan(np.zeros((0, 4), np.float32)))
    assert probs.shape == (0, 4) and probs.dtype == np.float32


def test_non_finite_points_are_background(segmenter, scene):
    pts = scene[0][:5000].copy()
    pts[::7, 0] = np.nan
    pts[::11, 1] = np.inf
    pts[::13, :3] = 1e9
    bad = ~np.isfinite(pts[:, :3]).all(1) | (np.abs(pts[:, :3]) > 1e8).any(1)
    with np.errstate(invalid="raise", divide="raise"):
        probs = segmenter.predict(Scan(pts))
    assert np.isfinite(probs).all() and np.allclose(probs.sum(1), 1.0, atol=1e-5)
    assert (probs[bad, 0] == 1.0).all()


def test_points_outside_view_are_background(segmenter):
    # Straight up and at the origin: outside the 64-row view.
    pts = np.array([[0, 0, 10, 0], [0, 0, 0, 0], [1, 0, 20, 0]], np.float32)
    probs = segmenter.predict(Scan(pts))
    assert np.array_equal(probs, np.tile(np.array([1, 0, 0, 0], np.float32), (3, 1)))


def test_registered_and_options():
    from dtsbench.plugins import load

    cls = load("segmenters", "projection")
    assert cls is ProjectionSegmenter
    seg = cls(min_beta_deg=8.0, softness=0.3)
    assert seg.min_beta_deg == 8.0
    with pytest.raises(PluginError, match="softness"):
        cls(softness=0)
    with pytest.raises(PluginError, match="view"):
        cls(view="nope")
    with pytest.raises(PluginError, match="max_gap"):
        cls(max_gap=True)
    with pytest.raises(PluginError, match="class_weights"):
        cls(class_weights=[1.0, 2.0])
    # Priors as plain data (YAML / JSON): the car interval moved far away -> no car any more.
    priors = {
        name: dict(length=[0.3, 1.0], width=[0, 1], top=[1, 2], bottom=[-1, 1]) for name in OBJECTS.names[1:]
    }
    priors["car"] = dict(length=[40, 50], width=[0, 1], top=[10, 20], bottom=[-1, 1])
    seg = cls(priors=priors)
    assert seg.priors["car"].length == (40.0, 50.0)
    with pytest.raises(PluginError, match="priors"):
        cls(priors={"car": priors["car"]})
    with pytest.raises(PluginError, match="priors"):
        cls(priors={**priors, "car": {"length": "long"}})


def test_soft_box():
    x = np.array([0.0, 1.0, 1.5, 2.0, 3.0])
    s = soft_box(x, 1.0, 2.0, 0.5)
    assert np.allclose(s[1:4], 1.0)
    assert np.isclose(s[0], np.exp(-2.0)) and np.isclose(s[4], np.exp(-2.0))


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(0, 300),
    scale=st.floats(0.5, 80.0),
    seed=st.integers(0, 2**31 - 1),
)
def test_probabilities_valid_for_random_clouds(n, scale, seed):
    rng = np.random.default_rng(seed)
    pts = np.zeros((n, 4), np.float32)
    pts[:, :3] = rng.normal(0, scale, (n, 3))
    pts[:, 2] *= 0.1
    if n > 4:
        pts[: n // 4] = pts[n // 4 : 2 * (n // 4)]  # duplicates share pixels
    probs = ProjectionSegmenter().predict(Scan(pts))
    assert probs.shape == (n, 4) and probs.dtype == np.float32
    assert np.isfinite(probs).all() and (probs >= 0).all()
    assert np.allclose(probs.sum(1), 1.0, atol=1e-5)


def _real_frames():
    """The three labelled SemanticKITTI frames as (points, OBJECTS labels with -1 ignore)."""
    from dtsbench import open_dataset
    from dtsbench.errors import DtsbenchError

    try:
        ds = open_dataset(SEMANTICKITTI, format="semantic_kitti", classes="objects")
    except (ImportError, DtsbenchError):  # the reader is not there yet: read the files here
        return _raw_frames()
    seq = ds.sequence(ds.sequences[0])
    out = []
    for i in range(len(seq)):
        fr = seq.frame(i)
        if fr.labels is not None:
            out.append((fr.scan.points, fr.labels))
    return out


def _raw_frames():
    """The same, read with numpy (SemanticKITTI's learning map reduced to OBJECTS)."""
    root = SEMANTICKITTI / "sequences" / "00"
    out = []
    for label_file in sorted((root / "labels").glob("*.label")):
        pts = np.fromfile(root / "velodyne" / (label_file.stem + ".bin"), np.float32).reshape(-1, 4)
        sem = np.fromfile(label_file, np.uint32) & 0xFFFF
        lab = np.zeros(len(sem), np.int64)
        lab[np.isin(sem, [10, 252])] = 1
        lab[np.isin(sem, [30, 254])] = 2
        lab[np.isin(sem, [31, 32, 253, 255])] = 3
        lab[np.isin(sem, [0, 1, 52, 99])] = -1  # learning class "unlabeled": ignored
        out.append((pts, lab))
    return out


@pytest.mark.skipif(not SEMANTICKITTI.is_dir(), reason="real SemanticKITTI data not present")
def test_real_semantickitti_car_iou(segmenter):
    frames = _real_frames()
    assert len(frames) == 3
    inter = union = 0
    for pts, lab in frames:
        pred = segmenter.predict(Scan(pts)).argmax(1)
        scored = lab >= 0
        gt_car = (lab == 1) & scored
        pr_car = (pred == 1) & scored
        inter += int((gt_car & pr_car).sum())
        union += int((gt_car | pr_car).sum())
    assert inter / union >= 0.5


def test_beta_criterion_cuts_at_depth_jumps():
    from dtsbench.segmenters.projection.range_segments import segment_range_image

    # A 16 x 64 patch of rays; a wall at 10 m, and 3 m in front of it a block of columns 20..39.
    h, w = 16, 64
    el = np.radians(np.linspace(2, -10, h))[:, None]
    az = np.radians(np.linspace(20, -20, w))[None, :]
    d = np.stack(np.broadcast_arrays(np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)), -1)
    rng = np.full((h, w), 10.0, np.float32)
    rng[:, 20:40] = 7.0
    xyz = (d * rng[..., None]).astype(np.float32)
    obj = np.ones((h, w), bool)
    none = np.zeros((h, w), bool)
    labels = segment_range_image(xyz, rng, obj, none, wrap=False)
    assert labels.min() >= 0
    assert len(np.unique(labels)) == 3  # wall left, block, wall right (the block hides the link)
    assert len(np.unique(labels[:, 20:40])) == 1
    assert labels[0, 0] != labels[0, 25] != labels[0, 50]
    # Without the jump it is one surface; with the wall wrapping around in azimuth, left and
    # right parts of a full-turn image would join.
    flat = segment_range_image((d * 10.0).astype(np.float32), np.full((h, w), 10.0, np.float32), obj, none)
    assert len(np.unique(flat)) == 1
    # Empty pixels are looked past (up to max_skip), ground pixels are not.
    gap = obj.copy()
    gap[:, 10] = False
    assert len(np.unique(segment_range_image(xyz, rng, gap, none, wrap=False)[gap])) == 3
    assert len(np.unique(segment_range_image(xyz, rng, gap, ~gap, wrap=False)[gap])) == 4


def test_simulated_scans(tmp_path):
    """The simulator's scans (KITTI tracking layout, exact point labels): cars are found."""
    from dtsbench import open_dataset
    from dtsbench.sim.writer import simulate

    root = simulate(tmp_path / "sim", sequences=1, frames=2, seed=4242)
    ds = open_dataset(root, classes="objects")
    seg = ProjectionSegmenter()
    inter = union = 0
    for scan, labels in ds.sequence(ds.sequences[0]):
        probs = seg.predict(scan)
        assert probs.shape == (len(scan), 4) and np.allclose(probs.sum(1), 1.0, atol=1e-5)
        pred = probs.argmax(1)
        ok = labels >= 0
        inter += int(((pred == 1) & (labels == 1) & ok).sum())
        union += int((((pred == 1) | (labels == 1)) & ok).sum())
    assert union > 0 and inter / union >= 0.6
