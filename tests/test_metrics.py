"""The IoU scorer: hand-computed counts, merging, the absent-class rule, summing before dividing."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dtsbench.labels import IGNORE, OBJECTS
from dtsbench.metrics import ConfusionMatrix, scored_classes


def test_hand_computed_example():
    #        class:  0  0  1  1  2  ign 3
    gt = np.array([0, 0, 1, 1, 2, IGNORE, 3])
    pred = np.array([0, 1, 1, 1, 0, 2, 3])
    cm = ConfusionMatrix(5).update(gt, pred)
    expected = np.zeros((5, 5), dtype=np.int64)
    expected[0, 0] = 1  # background right
    expected[0, 1] = 1  # background taken for car
    expected[1, 1] = 2  # cars right
    expected[2, 0] = 1  # pedestrian missed; the ignored point predicted 2 is not counted
    expected[3, 3] = 1
    assert np.array_equal(cm.matrix, expected)
    iou = cm.compute()
    # class 0: TP 1, FP 1 (ped -> bg), FN 1 (bg -> car) -> 1/3
    # class 1: TP 2, FP 1, FN 0 -> 2/3;  class 2: TP 0, FN 1 -> 0;  class 3: 1;  class 4 absent -> NaN
    assert iou[:4] == pytest.approx([1 / 3, 2 / 3, 0.0, 1.0])
    assert math.isnan(iou[4])
    assert cm.miou([1, 2, 3, 4]) == pytest.approx((2 / 3 + 0 + 1) / 3)  # the absent class is left out
    assert cm.total == 6
    tp = np.diag(cm.matrix)
    assert list(tp) == [1, 2, 0, 1, 0] and list(cm.matrix.sum(0) - tp) == [1, 1, 0, 0, 0]
    assert list(cm.matrix.sum(1) - tp) == [1, 0, 1, 0, 0]


def test_sums_before_dividing_not_mean_of_scans():
    cm = ConfusionMatrix(2)
    cm.update(np.array([1]), np.array([1]))            # scan 1: car IoU 1
    cm.update(np.array([1, 1, 1]), np.array([0, 0, 0]))  # scan 2: car IoU 0
    assert cm.compute()[1] == pytest.approx(1 / 4)       # not (1 + 0) / 2


def test_scored_classes():
    assert scored_classes(OBJECTS) == (1, 2, 3)
    from dtsbench.labels import get_class_set

    try:
        sk = get_class_set("semantic-kitti-19")
    except Exception:
        pytest.skip("semantic-kitti-19 class set not available")
    assert scored_classes(sk) == tuple(range(19))


def test_bad_input_refused():
    cm = ConfusionMatrix(4)
    with pytest.raises(ValueError):
        cm.update(np.array([0, 1]), np.array([0]))
    with pytest.raises(ValueError):
        cm.update(np.array([0, 1]), np.array([0, 4]))
    with pytest.raises(ValueError):
        cm.update(np.array([5]), np.array([0]))
    with pytest.raises(ValueError):
        cm.merge(ConfusionMatrix(3))
    cm.update(np.array([IGNORE, IGNORE]), np.array([1, 2]))  # all ignored: nothing counted
    assert cm.total == 0 and np.isnan(cm.compute()).all()


def test_reset_and_serialise():
    cm = ConfusionMatrix(3).update(np.array([0, 1, 2]), np.array([0, 2, 2]))
    again = ConfusionMatrix.fromlist(cm.tolist())
    assert again == cm
    cm.reset()
    assert cm.total == 0 and again.total == 3


@settings(max_examples=60, deadline=None)
@given(
    c=st.integers(1, 6),
    n=st.integers(0, 300),
    cuts=st.lists(st.integers(0, 300), max_size=5),
    seed=st.integers(0, 2**31 - 1),
)
def test_merge_of_parts_equals_whole(c, n, cuts, seed):
    rng = np.random.default_rng(seed)
    gt = rng.integers(-1, c, size=n)  # -1 = IGNORE
    pred = rng.integers(0, c, size=n)
    whole = ConfusionMatrix(c).update(gt, pred)
    bounds = sorted({0, n, *[min(x, n) for x in cuts]})
    parts = [ConfusionMatrix(c).update(gt[a:b], pred[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]
    merged = ConfusionMatrix(c)
    for p in parts:
        merged.merge(p)
    assert merged == whole
    assert sum(parts, ConfusionMatrix(c)) == whole
    np.testing.assert_array_equal(np.isnan(merged.compute()), np.isnan(whole.compute()))
    assert whole.total == int((gt != IGNORE).sum())


@settings(max_examples=40, deadline=None)
@given(c=st.integers(1, 6), n=st.integers(1, 200), seed=st.integers(0, 2**31 - 1))
def test_iou_bounds_and_perfect_prediction(c, n, seed):
    rng = np.random.default_rng(seed)
    gt = rng.integers(-1, c, size=n)
    pred = rng.integers(0, c, size=n)
    iou = ConfusionMatrix(c).update(gt, pred).compute()
    ok = ~np.isnan(iou)
    assert ((iou[ok] >= 0) & (iou[ok] <= 1)).all()
    perfect = ConfusionMatrix(c).update(gt, np.where(gt == IGNORE, 0, gt)).compute()
    present = np.isin(np.arange(c), gt[gt != IGNORE])
    assert np.allclose(perfect[present], 1.0)
    assert np.isnan(perfect[~present]).all()
