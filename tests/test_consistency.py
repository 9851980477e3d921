"""Temporal consistency: flip rate and VC_n on hand-made sequences with a known answer."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dtsbench.datasets.base import Frame
from dtsbench.labels import IGNORE
from dtsbench.metrics.consistency import TemporalConsistency, same_surface
from dtsbench.scan import Scan

C = 4


def flip_counts(match, gt_prev, pred_prev, gt_cur, pred_cur, num_classes):
    """Reference model: per ground-truth class, (pairs, flips) between two scans."""
    pair = same_surface(match, gt_prev, gt_cur)
    flipped = pair & (pred_prev[np.where(pair, match, 0)] != pred_cur)
    return (np.bincount(gt_cur[pair], minlength=num_classes)[:num_classes],
            np.bincount(gt_cur[flipped], minlength=num_classes)[:num_classes])


def consistency_of(frames, preds, num_classes, **options):
    """One sequence's frames and the labels of each -> its ConsistencyResult."""
    tc = TemporalConsistency(num_classes, **options)
    for frame, pred in zip(frames, preds):
        tc.update(frame, pred)
    return tc.compute()


def identity(prev: Scan, cur: Scan) -> np.ndarray:
    """Point i of one scan is point i of the next (identical point sets)."""
    assert len(prev) == len(cur)
    return np.arange(len(cur), dtype=np.int64)


def static_frames(gt: np.ndarray, scans: int, seq: str = "s", instances=None) -> list[Frame]:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(len(gt), 4)).astype(np.float32)
    return [
        Frame(Scan(pts, timestamp=0.1 * t, sequence=seq, frame=t), gt.copy(), instances)
        for t in range(scans)
    ]


def tc(**kw) -> TemporalConsistency:
    kw.setdefault("associate", identity)
    return TemporalConsistency(C, **kw)


def test_hand_example_flips_and_pairs():
    # 6 points; point 5 is IGNORE; point 4 changes class between scans (not a pair).
    gt0 = np.array([0, 1, 1, 2, 3, IGNORE])
    gt1 = np.array([0, 1, 1, 2, 2, IGNORE])
    p0 = np.array([0, 1, 1, 2, 3, 0])
    p1 = np.array([0, 1, 2, 0, 0, 3])
    pts = np.zeros((6, 4), np.float32)
    f0 = Frame(Scan(pts, sequence="a", frame=0), gt0)
    f1 = Frame(Scan(pts, sequence="a", frame=1), gt1)
    t = tc(n=3)
    t.update(f0, p0)
    t.update(f1, p1)
    r = t.compute()
    assert r.pairs.tolist() == [1, 2, 1, 0]
    assert r.flips.tolist() == [0, 1, 1, 0]
    np.testing.assert_allclose(r.flip_rate_per_class[:3], [0.0, 0.5, 1.0])
    assert np.isnan(r.flip_rate_per_class[3])  # no cyclist pair: absent, not 0
    assert r.flip_rate() == pytest.approx(2 / 4)
    assert r.flip_rate([1, 2, 3]) == pytest.approx(2 / 3)
    assert np.isnan(r.vc(3))  # only two scans: no 3-scan window
    # the pure function agrees
    pairs, flips = flip_counts(np.arange(6), gt0, p0, gt1, p1, C)
    assert pairs.tolist() == r.pairs.tolist() and flips.tolist() == r.flips.tolist()


def test_vc_n_hand_example():
    # 3 points over 4 scans, all class 1. Point 0 steady, point 1 flips at scan 2, point 2 at 3.
    gt = np.array([1, 1, 1])
    preds = [np.array([1, 1, 1]), np.array([1, 1, 1]), np.array([1, 2, 1]), np.array([1, 2, 2])]
    r = consistency_of(static_frames(gt, 4), preds, C, n=3, associate=identity)
    # windows of 3: scans (0,1,2) and (1,2,3), 3 points each = 6
    assert r.windows[r.ns.index(3), 1] == 6
    # steady windows: point 0 both; point 1 neither; point 2 the first -> 3
    assert r.steady[r.ns.index(3), 1] == 3
    assert r.vc(3) == pytest.approx(0.5)
    # pairs: 3 transitions x 3 points = 9; flips: point 1 at 1->2, point 2 at 2->3
    assert r.pairs[1] == 9 and r.flips[1] == 2


def test_oracle_and_constant_agent_never_flip():
    rng = np.random.default_rng(1)
    gt = rng.integers(0, C, size=500)
    gt[:20] = IGNORE
    frames = static_frames(gt, 6)
    oracle = consistency_of(frames, [f.labels for f in frames], C, n=(3, 5), associate=identity)
    assert oracle.flip_rate() == 0.0
    assert oracle.vc(5) == 1.0 and oracle.vc(3) == 1.0
    const = consistency_of(frames, [np.full(500, 2) for _ in frames], C, associate=identity)
    assert const.flip_rate() == 0.0
    assert oracle.pairs.sum() == 480 * 5


def test_random_permutation_per_scan_raises_flip_rate():
    rng = np.random.default_rng(2)
    gt = rng.integers(0, C, size=1000)
    frames = static_frames(gt, 10)
    preds = [rng.permutation(C)[f.labels] for f in frames]
    r = consistency_of(frames, preds, C, associate=identity)
    # a class keeps its label between two random permutations with probability 1/C
    assert 0.5 < r.flip_rate() < 0.95
    assert r.vc(5) < 0.05


def test_changing_ground_truth_and_instances_are_not_pairs():
    gt = np.array([1, 1, 2])
    inst0 = np.array([5, 6, 0])
    inst1 = np.array([5, 7, 0])  # point 1: same class, another object
    pts = np.zeros((3, 4), np.float32)
    t = tc()
    t.update(Frame(Scan(pts, sequence="a"), gt, inst0), np.array([1, 1, 2]))
    t.update(Frame(Scan(pts, sequence="a", frame=1), gt, inst1), np.array([1, 0, 2]))
    r = t.compute()
    assert r.pairs.tolist() == [0, 1, 1, 0] and r.flips.sum() == 0
    t2 = tc(use_instances=False)
    t2.update(Frame(Scan(pts, sequence="a"), gt, inst0), np.array([1, 1, 2]))
    t2.update(Frame(Scan(pts, sequence="a", frame=1), gt, inst1), np.array([1, 0, 2]))
    assert t2.compute().flips[1] == 1


def test_unmatched_points_and_new_sequence_break_the_chain():
    gt = np.array([1, 1])
    pts = np.zeros((2, 4), np.float32)
    none = lambda prev, cur: np.full(len(cur), -1, dtype=np.int64)  # noqa: E731
    t = tc(associate=none)
    t.update(Frame(Scan(pts, sequence="a"), gt), gt)
    t.update(Frame(Scan(pts, sequence="a", frame=1), gt), gt)
    assert t.compute().pairs.sum() == 0
    t = tc()
    t.update(Frame(Scan(pts, sequence="a"), gt), gt)
    t.update(Frame(Scan(pts, sequence="b"), gt), np.array([2, 2]))  # not linked to "a"
    assert t.compute().pairs.sum() == 0


def test_frames_without_ground_truth_count_nothing():
    pts = np.zeros((3, 4), np.float32)
    t = tc()
    t.update(Frame(Scan(pts, sequence="a"), None), np.array([1, 2, 3]))
    t.update(Frame(Scan(pts, sequence="a", frame=1), None), np.array([3, 2, 1]))
    assert t.compute().pairs.sum() == 0


def test_bad_shapes_are_refused():
    t = tc()
    with pytest.raises(ValueError, match="predicted labels"):
        t.update(Frame(Scan(np.zeros((3, 4), np.float32)), np.zeros(3, np.int64)), np.zeros(2))
    with pytest.raises(ValueError, match="n >= 2"):
        TemporalConsistency(C, n=1)


def test_record_is_json_ready():
    import json

    frames = static_frames(np.array([0, 1, 2, 3]), 3)
    r = consistency_of(frames, [f.labels for f in frames], C, n=3, associate=identity)
    rec = r.as_record(("background", "car", "pedestrian", "cyclist"), scored=(1, 2, 3))
    json.dumps(rec)
    assert rec["flip_rate"] == 0.0 and rec["vc3"] == 1.0
    assert rec["flip_rate_per_class"]["car"] == 0.0


labels_st = st.lists(st.integers(-1, C - 1), min_size=1, max_size=30)


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_merge_of_sequences_equals_one_accumulator(data):
    n_pts = data.draw(st.integers(1, 20))
    arr = st.lists(st.integers(-1, C - 1), min_size=n_pts, max_size=n_pts).map(np.array)
    pred = st.lists(st.integers(0, C - 1), min_size=n_pts, max_size=n_pts).map(np.array)
    seqs = []
    for s in range(data.draw(st.integers(1, 3))):
        length = data.draw(st.integers(1, 5))
        pts = np.zeros((n_pts, 4), np.float32)
        seqs.append([(Frame(Scan(pts, sequence=str(s), frame=t), data.draw(arr)), data.draw(pred))
                     for t in range(length)])
    whole = tc(n=(3, 4))
    parts = []
    for seq in seqs:
        part = tc(n=(3, 4))
        for f, p in seq:
            whole.update(f, p)
            part.update(f, p)
        parts.append(part)
    total = tc(n=(3, 4))
    for p in parts:
        total.merge(p)
    a, b = whole.compute(), total.compute()
    assert np.array_equal(a.windows, b.windows) and np.array_equal(a.steady, b.steady)
    # flip rate is 1 - VC_2, and VC_n never increases with n
    fr = a.flip_rate()
    if not np.isnan(fr):
        assert fr == pytest.approx(1 - a.vc(2))
    assert np.all(a.windows[1:] <= a.windows[:-1]) and np.all(a.steady <= a.windows)


def test_with_the_real_association_on_a_moving_sensor():
    association = pytest.importorskip("dtsbench.fusers.association")
    rng = np.random.default_rng(3)
    # a static world: a grid of points on walls around the sensor path, 5 m to 20 m away
    world = np.concatenate([
        np.c_[rng.uniform(0, 40, 3000), np.full(3000, 8.0), rng.uniform(-1.5, 2, 3000)],
        np.c_[rng.uniform(0, 40, 3000), np.full(3000, -8.0), rng.uniform(-1.5, 2, 3000)],
    ])
    gt = (np.arange(len(world)) // 1500).astype(np.int64) % C
    frames = []
    for t in range(5):
        pose = np.eye(4)
        pose[0, 3] = 1.0 * t  # 1 m per scan forward
        local = world - pose[:3, 3]
        pts = np.c_[local, np.zeros(len(world))].astype(np.float32)
        perm = rng.permutation(len(world))  # the order of points differs scan to scan
        frames.append(Frame(Scan(pts[perm], pose=pose, timestamp=0.1 * t, sequence="m", frame=t), gt[perm]))
    gate = getattr(association, "DEFAULT_GATE", 0.5)
    oracle = consistency_of(frames, [f.labels for f in frames], C, n=3, gate=gate)
    assert oracle.pairs.sum() > 0.8 * 4 * len(world)
    assert oracle.flip_rate() == 0.0
    noisy = consistency_of(frames, [rng.permutation(C)[f.labels] for f in frames], C, gate=gate)
    assert noisy.flip_rate() > 0.3
