"""Is the gain real (issue 28)? The paired bootstrap's coverage and its zero gain, the tables'
marks, and the Bayes filter improving a network's flipped labels more the more scans it sees."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dtsbench.fusers.bayes import BayesFuser
from dtsbench.labels import OBJECTS
from dtsbench.metrics.bootstrap import attach_intervals, excludes_zero, intervals, resample_weights, scan_iu
from dtsbench.scan import Scan


def synthetic(rng, n, p, g):
    """n scans of one class: unions 50-500 points, intersections binomial around IoU p (a scan's
    own quality varies), the other fuser's around p + g on the same scans."""
    u = rng.integers(50, 500, n)
    q = np.clip(p + rng.normal(0, 0.05, n), 0.01, 0.99)
    a = rng.binomial(u, q)
    b = rng.binomial(u, np.clip(q + g, 0, 1))
    return (a[:, None], u[:, None]), (b[:, None], u[:, None])


@settings(max_examples=4, deadline=None)
@given(st.integers(0, 2**16), st.floats(0.3, 0.7), st.floats(-0.1, 0.1))
def test_coverage_is_about_nominal(seed, p, g):
    rng = np.random.default_rng(seed)
    trials, cover_iou, cover_gain = 150, 0, 0
    for t in range(trials):
        base, other = synthetic(rng, 40, p, g)
        ci = intervals({"none": base, "f": other}, "none", [0], resamples=300, seed=t)
        lo, hi = ci["none"]["iou"][0]
        cover_iou += lo <= p <= hi
        lo, hi = ci["f"]["gain"][0]
        cover_gain += lo <= g <= hi
    assert 0.85 <= cover_iou / trials <= 1.0 and 0.85 <= cover_gain / trials <= 1.0, (cover_iou, cover_gain)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**16), st.integers(2, 30))
def test_a_fuser_equal_to_none_gains_exactly_zero(seed, n):
    rng = np.random.default_rng(seed)
    base, _ = synthetic(rng, n, 0.5, 0.0)
    ci = intervals({"none": base, "same": base}, "none", [0], resamples=200, seed=seed)
    assert ci["same"]["gain"][0] == [0.0, 0.0] and not excludes_zero(ci["same"]["miou_gain"])
    assert ci["_meta"]["resamples"] == 200 and ci["_meta"]["unit"] == "scan"


def test_resampling_is_seeded_and_paired_over_sequences():
    w = resample_weights(7, 50, seed=3)
    assert (w.sum(axis=1) == 7).all() and np.array_equal(w, resample_weights(7, 50, seed=3))
    recs = []
    for f in ("none", "bayes"):
        recs.append({"fuser": f, "scan_counts": {"sequence": ["a", "a", "b"], "intersection": [[1, 2]] * 3,
                                                 "union": [[2, 4]] * 3}})
    attach_intervals(recs, type(OBJECTS)("two", ("background", "car"), ((0, 0, 0),) * 2))
    assert recs[1]["bootstrap"]["unit"] == "sequence" and recs[1]["bootstrap"]["units"] == 2
    assert recs[1]["gain_ci"]["car"] == [0.0, 0.0] and recs[0]["iou_ci"]["car"] == [0.5, 0.5]


def test_gains_whose_interval_excludes_zero_are_marked():
    from rich.console import Console

    from dtsbench.outputs.tables import iou_table

    def rec(f, v, ci=None):
        r = {"sequence": "00", "segmenter": "s", "fuser": f, "classes": "objects", "miou": v,
             "scored_classes": ["car", "pedestrian", "cyclist"], "iou": {"car": v, "pedestrian": v, "cyclist": v}}
        if ci:
            r.update(gain_ci={"car": ci, "pedestrian": [-0.01, 0.02], "cyclist": None}, miou_gain_ci=ci,
                     bootstrap={"resamples": 9, "seed": 0, "level": 0.95, "unit": "scan"})
        return r

    con = Console(width=100, record=True)
    con.print(iou_table([rec("none", 0.5), rec("bayes", 0.6, [0.05, 0.15])]))
    text = con.export_text()
    assert text.count("(+10.0)*") == 2 and text.count("(+10.0)") == 4 and "9 resamples" in text


@settings(max_examples=5, deadline=None)
@given(st.integers(0, 2**16), st.floats(0.1, 0.3))
def test_bayes_improves_flipped_ground_truth_more_with_more_scans(seed, q):
    """A static scene; each scan's predictions are the ground truth with each label flipped to
    another class with probability q, as hard labels with the matching likelihood (1 - q)."""
    rng = np.random.default_rng(seed)
    c, grid = 4, np.arange(-12, 13) * 3.0
    xyz = np.stack(np.meshgrid(grid, grid, [0.0]), -1).reshape(-1, 3)
    xyz = xyz[np.hypot(xyz[:, 0], xyz[:, 1]) > 4]
    n = len(xyz)
    gt = rng.integers(0, c, n)
    table = np.full((c, c), q / (c - 1), np.float32)
    np.fill_diagonal(table, 1 - q)
    pts = np.zeros((n, 4), np.float32)
    pts[:, :3] = xyz
    bayes = BayesFuser()
    gains, acc = [], {"none": np.zeros((2, c)), "bayes": np.zeros((2, c))}
    for t in range(12):
        flip = rng.random(n) < q
        pred = np.where(flip, (gt + rng.integers(1, c, n)) % c, gt)
        fused = bayes.update(Scan(pts, frame=t, sequence="00"), table[pred]).argmax(axis=1)
        for f, lab in (("none", pred), ("bayes", fused)):
            i, u = scan_iu(gt, lab, c)
            acc[f] += [i, u]
        miou = {f: np.mean(a[0] / a[1]) for f, a in acc.items()}
        gains.append(miou["bayes"] - miou["none"])
    assert abs(gains[0]) < 1e-12                       # one scan: nothing to fuse
    assert gains[2] > 0 and gains[11] > gains[2] + 0.02   # and the gain grows with the scans


def test_19_class_table_iv_fits_100_columns():
    from rich.console import Console

    from dtsbench.labels import SEMANTIC_KITTI_19
    from dtsbench.outputs.tables import iou_table, totals_table

    names = list(SEMANTIC_KITTI_19.names)
    rng = np.random.default_rng(0)

    def rec(seq, f):
        iou = {n: float(v) for n, v in zip(names, rng.uniform(0, 1, len(names)))}
        return {"sequence": seq, "segmenter": "predictions", "fuser": f, "classes": "semantic-kitti-19",
                "scored_classes": names, "iou": iou, "miou": 0.5, "miou_official": 0.4, "scans": 3,
                "scored_scans": 3, "gain_ci": {n: [0.01, 0.2] for n in names}, "miou_gain_ci": [-0.1, 0.1],
                "bootstrap": {"resamples": 1000, "seed": 0, "level": 0.95, "unit": "scan"}}

    fusers = ["none", "bayes", "vote", "ema", "bayes-assoc"]
    recs = [rec(s, f) for s in ("00", "01") for f in fusers]
    totals = [rec("total", f) for f in fusers]
    for table in (iou_table(recs, totals), totals_table(totals, names)):
        con = Console(width=100, record=True)
        con.print(table)
        lines = con.export_text().splitlines()
        assert max(map(len, lines)) <= 100 and not any("…" in ln for ln in lines)
        assert all(any(n in ln for ln in lines) for n in names)
