"""Property tests of the binary Bayes filter (pure functions and BayesFuser.update)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dtsbench.fusers import logodds as lo
from dtsbench.fusers.bayes import BayesFuser
from dtsbench.scan import Scan

EPS = 1e-4  # passed explicitly: the properties hold for any eps, with priors inside [eps, 1-eps]
# Measurements inside the clipping range, so the closed forms below hold exactly.
meas = st.floats(min_value=EPS, max_value=1 - EPS, allow_nan=False)
priors = st.floats(min_value=0.01, max_value=0.99)
seqs = st.lists(meas, min_size=1, max_size=30)
# Any input in [0, 1], the end points included.
any_prob = st.one_of(st.sampled_from([0.0, 1.0]), st.floats(min_value=0.0, max_value=1.0))


def _logit(p):
    return np.log(p) - np.log1p(-p)


def _fuse(xs, p0, clamp=None):
    l0 = np.array([_logit(p0)])
    return float(lo.fuse([np.array([x]) for x in xs], l0, eps=EPS, clamp=clamp)[0])


def _static_scan(n: int, frame: int) -> Scan:
    """n points, the same every frame, fixed pose: each point is matched to itself."""
    theta = 2 * np.pi * np.arange(n) / max(n, 1)  # on a 10 m circle: metres apart
    pts = np.zeros((n, 4), np.float32)
    pts[:, 0] = 10 * np.cos(theta)
    pts[:, 1] = 10 * np.sin(theta)
    return Scan(pts, pose=np.eye(4), frame=frame)


@given(seqs, priors)
def test_logodds_additivity_closed_form(xs, p0):
    """After xi_1..xi_n the log odds are sum(logit(xi_i)) - (n - 1) l_0."""
    l0 = _logit(p0)
    expected = sum(_logit(x) for x in xs) - (len(xs) - 1) * l0
    assert _fuse(xs, p0) == pytest.approx(expected, rel=1e-9, abs=1e-9)


@given(seqs, seqs, priors)
def test_fusing_a_then_b_equals_their_concatenation(a, b, p0):
    l0 = np.array([_logit(p0)])
    la = lo.fuse([np.array([x]) for x in a], l0, eps=EPS, clamp=None)
    lab = lo.fuse([np.array([x]) for x in b], l0, eps=EPS, clamp=None, l_start=la)
    assert float(lab[0]) == pytest.approx(_fuse(a + b, p0), rel=1e-9, abs=1e-9)


@given(seqs, priors)
def test_measurement_equal_to_prior_leaves_belief_unchanged(xs, p0):
    l0 = np.array([_logit(p0)])
    l = lo.fuse([np.array([x]) for x in xs], l0, eps=EPS, clamp=None)
    after = lo.update(l, np.array([p0]), l0, eps=EPS, clamp=None)
    assert float(after[0]) == pytest.approx(float(l[0]), abs=1e-9)


@given(seqs)
def test_uniform_binary_prior_term_vanishes(xs):
    """With the binary filter's uniform prior (0.5, l_0 = 0) the belief is the sum of logits."""
    l0 = lo.prior_logodds(0.5, 1)
    assert l0[0] == 0.0
    assert _fuse(xs, 0.5) == pytest.approx(sum(_logit(x) for x in xs), rel=1e-9, abs=1e-9)


@given(st.integers(min_value=2, max_value=8))
def test_uniform_class_prior_is_one_over_c(c):
    """prior="uniform" is 1/C per class: a measurement of 1/C leaves every belief unchanged."""
    l0 = lo.prior_logodds("uniform", c)
    np.testing.assert_allclose(l0, _logit(1.0 / c))
    l = np.linspace(-3, 3, c)
    np.testing.assert_allclose(lo.update(l, np.full(c, 1.0 / c), l0, eps=EPS, clamp=None), l, atol=1e-12)


@given(seqs, priors, st.randoms(use_true_random=False))
def test_belief_does_not_depend_on_measurement_order(xs, p0, rnd):
    shuffled = list(xs)
    rnd.shuffle(shuffled)
    assert _fuse(shuffled, p0) == pytest.approx(_fuse(xs, p0), rel=1e-9, abs=1e-9)


@given(priors, st.floats(min_value=0.01, max_value=0.98), st.integers(min_value=2, max_value=40))
def test_repeated_measurements_above_prior_converge_monotonically_to_one(p0, frac, n):
    x = p0 + frac * (1 - p0 - 2 * EPS) + EPS  # strictly between p0 and 1
    if not x > p0 + 1e-9:
        return
    l0 = np.array([_logit(p0)])
    l, trace = l0, []
    for _ in range(n):
        l = lo.update(l, np.array([x]), l0, eps=EPS, clamp=None)
        trace.append(float(l[0]))
    assert all(b > a for a, b in zip(trace, trace[1:]))  # strictly up in log odds
    beliefs = lo.sigmoid(np.array(trace))
    assert (np.diff(beliefs) >= 0).all() and beliefs[-1] > float(lo.sigmoid(l0)[0])
    # belief -> 1: after enough steps it passes any level below 1
    m = int(np.ceil((_logit(1 - 1e-6) - l0[0]) / (_logit(x) - l0[0]))) + 1
    assert float(lo.sigmoid(np.array([_fuse([x] * m, p0)]))[0]) > 1 - 1e-6
    # unbounded: log odds grow linearly, l_n = l_0 + n (logit(x) - l_0)
    assert float(l[0]) == pytest.approx(l0[0] + n * (_logit(x) - l0[0]), rel=1e-9)


@given(priors, st.floats(min_value=0.01, max_value=0.98), st.integers(min_value=2, max_value=40))
def test_repeated_measurements_below_prior_converge_monotonically_to_zero(p0, frac, n):
    x = p0 - frac * (p0 - 2 * EPS) - EPS  # strictly between 0 and p0
    if not x < p0 - 1e-9:
        return
    l0 = np.array([_logit(p0)])
    l, trace = l0, []
    for _ in range(n):
        l = lo.update(l, np.array([x]), l0, eps=EPS, clamp=None)
        trace.append(float(l[0]))
    assert all(b < a for a, b in zip(trace, trace[1:]))  # strictly down in log odds
    beliefs = lo.sigmoid(np.array(trace))
    assert (np.diff(beliefs) <= 0).all() and beliefs[-1] < float(lo.sigmoid(l0)[0])
    m = int(np.ceil((_logit(1e-6) - l0[0]) / (_logit(x) - l0[0]))) + 1
    assert float(lo.sigmoid(np.array([_fuse([x] * m, p0)]))[0]) < 1e-6


@given(priors, st.floats(min_value=0.05, max_value=1.0), st.floats(min_value=1.0, max_value=20.0))
def test_clamped_filter_reaches_and_holds_the_clamp_bound(p0, frac, clamp):
    l0 = np.array([_logit(p0)])
    up = p0 + frac * (1 - EPS - p0)
    down = p0 - frac * (p0 - EPS)
    for x, bound in ((up, clamp), (down, -clamp)):
        step = abs(_logit(x) - l0[0])
        if step < 1e-3:
            continue
        n = int(np.ceil((clamp + abs(l0[0])) / step)) + 2
        l, trace = l0, []
        for _ in range(n):
            l = lo.update(l, np.array([x]), l0, eps=EPS, clamp=clamp)
            trace.append(float(l[0]))
        assert all(abs(t) <= clamp + 1e-12 for t in trace)
        assert trace[-1] == pytest.approx(bound)
        diffs = np.diff(trace) * np.sign(bound)
        assert (diffs >= -1e-12).all()  # monotone towards the bound, then stays there


@given(seqs, priors)
def test_agrees_with_bayes_rule_in_probability_space(xs, p0):
    """The paper's ratio of the two posteriors, computed in probability space."""
    bel = p0
    for x in xs:
        # P(O | xi_1:t) / P(not O | xi_1:t) = xi/(1-xi) * bel/(1-bel) * (1-p0)/p0
        odds = (x / (1 - x)) * (bel / (1 - bel)) * ((1 - p0) / p0)
        bel = odds / (1 + odds)
        if not 1e-12 < bel < 1 - 1e-12:  # probability space itself runs out of precision
            return
    belief = float(lo.sigmoid(np.array([_fuse(xs, p0)]))[0])
    assert belief == pytest.approx(bel, rel=1e-7, abs=1e-9)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.lists(any_prob, min_size=3, max_size=3), min_size=1, max_size=6),
    st.integers(min_value=1, max_value=25),
    st.sampled_from([None, 10.0, 2.0]),
)
def test_no_nan_or_inf_for_any_input_in_unit_interval(rows, steps, clamp):
    probs = np.array(rows, dtype=np.float32)  # rows need not sum to 1: any value in [0, 1]
    f = BayesFuser(clamp="none" if clamp is None else clamp, pose="data")
    for t in range(steps):
        out = f.update(_static_scan(len(rows), t), probs if t % 2 else 1 - probs)
        assert np.isfinite(out).all() and np.isfinite(f.logodds).all()
    for x in (0.0, 1.0):
        assert np.isfinite(lo.logit(np.array([x]))).all()
        assert np.isfinite(lo.logit(np.array([x], np.float32))).all()


@settings(max_examples=30, deadline=None)
@given(st.lists(st.lists(meas, min_size=4, max_size=4), min_size=1, max_size=8))
def test_fuser_update_on_a_static_scan_follows_the_closed_form(measurements):
    """Through the public update(): n points seen in n scans, each matched to itself."""
    f = BayesFuser(clamp="none", eps=EPS, output="logodds", pose="data")
    l0 = _logit(0.25)
    probs = [np.tile(np.array(m, np.float32), (3, 1)) for m in measurements]
    for t, p in enumerate(probs):
        out = f.update(_static_scan(3, t), p)
    xs = np.array(measurements, dtype=np.float64)
    expected = _logit(np.clip(xs.astype(np.float32), EPS, 1 - EPS)).sum(0) - (len(xs) - 1) * l0
    np.testing.assert_allclose(out, np.tile(expected, (3, 1)), rtol=1e-4, atol=1e-3)
    assert out.argmax(1).tolist() == [int(np.argmax(expected))] * 3


def test_fuser_inference_is_arg_max_log_odds_and_softmax_rows_sum_to_one():
    f = BayesFuser(pose="data")
    p = np.array([[0.1, 0.6, 0.2, 0.1], [0.7, 0.1, 0.1, 0.1]], np.float32)
    for t in range(3):
        out = f.update(_static_scan(2, t), p)
    np.testing.assert_allclose(out.sum(1), 1.0, rtol=1e-5)
    assert out.argmax(1).tolist() == f.logodds.argmax(1).tolist() == [1, 0]


def test_unmatched_point_starts_from_the_prior():
    """A point with no correspondence: l_t = logit(xi_t) (l_{t-1} = l_0 cancels)."""
    f = BayesFuser(clamp="none", eps=EPS, output="logodds", pose="data")
    a = _static_scan(2, 0)
    f.update(a, np.full((2, 4), 0.9, np.float32))
    far = Scan(a.points + np.float32([100, 0, 0, 0]), pose=np.eye(4), frame=1)
    p = np.array([[0.1, 0.2, 0.3, 0.4]] * 2, np.float32)
    np.testing.assert_allclose(f.update(far, p), _logit(p.astype(np.float64)), rtol=1e-5)


def test_bad_options_are_refused():
    for kwargs in ({"prior": 1.5}, {"prior": "flat"}, {"gate": -1}, {"eps": 0.7},
                   {"motion": "warp"}, {"output": "labels"}, {"clamp": -2}):
        with pytest.raises(ValueError):
            BayesFuser(**kwargs)
    f = BayesFuser(prior=[0.5, 0.5], pose="data")
    with pytest.raises(ValueError, match="2 values for 4 classes"):
        f.update(_static_scan(1, 0), np.full((1, 4), 0.25, np.float32))


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.lists(any_prob, min_size=4, max_size=4), min_size=1, max_size=12),
    st.floats(min_value=0.5, max_value=30.0),
    st.floats(min_value=1e-6, max_value=0.2),
    st.sampled_from(["uniform", 0.3, [0.6, 0.2, 0.1, 0.1]]),
)
def test_clamped_fuser_in_odds_equals_the_log_odds_filter(measurements, clamp, eps, prior):
    """With a clamp the fuser runs in odds (one compiled pass); it is the same filter as the
    log-odds functions, step by step, to float32 rounding, and its softmax ranks as l_t does."""
    f = BayesFuser(clamp=clamp, eps=eps, prior=prior, output="logodds", pose="data")
    l0 = lo.prior_logodds(prior, 4)
    l_ref = None
    for t, m in enumerate(measurements):
        xi = np.tile(np.array(m, np.float32), (3, 1))
        out = f.update(_static_scan(3, t), xi)
        l_ref = lo.update(l0 if l_ref is None else l_ref, xi.astype(np.float64), l0, eps=eps, clamp=clamp)
        np.testing.assert_allclose(out, l_ref, rtol=1e-5, atol=2e-5 * (1 + clamp))
    soft = BayesFuser(clamp=clamp, eps=eps, prior=prior, pose="data")
    for t, m in enumerate(measurements):
        s = soft.update(_static_scan(3, t), np.tile(np.array(m, np.float32), (3, 1)))
    np.testing.assert_allclose(s.sum(1), 1.0, rtol=1e-5)
    top = l_ref[0].max()
    assert np.all(l_ref[0][s[0].argmax()] >= top - 1e-4 * (1 + clamp))
