"""Fuser-level properties of BayesFuser over random scenes, poses and permutations (issue 12 #13).

The cases of test_bayes_props.py give every point the same measurement and an identity pose, so
a fuser that handed each point *another* point's history, or whose reset() kept its state, still
passed them. Here every point has its own random measurements, the sensor moves by a random rigid
motion between scans and the points come in a random order; in both the compiled (odds, clamped)
and the numpy (log odds, unbounded) path:

- a point's belief comes from its own match only (its own previous measurement);
- reset() forgets: after it the fuser answers like a new one;
- permuting the points of a scan permutes the outputs.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dtsbench.fusers import logodds as lo
from dtsbench.fusers.bayes import BayesFuser
from dtsbench.scan import Scan

C = 4
EPS = 1e-3
PATHS = [dict(clamp="none"), dict(clamp=3.0)]  # numpy log-odds path, compiled odds path


def rigid(rng: np.random.Generator) -> np.ndarray:
    """A random sensor pose: any yaw, a little roll and pitch, metres of translation."""
    yaw, pitch, roll = rng.uniform(-np.pi, np.pi), rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1)
    cz, sz, cy, sy, cx, sx = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    T = np.eye(4)
    T[:3, :3] = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]]) @ np.array(
        [[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]]) @ np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    T[:3, 3] = rng.uniform(-5, 5, 3)
    return T


def scene(rng: np.random.Generator, n: int) -> np.ndarray:
    """n world points at least 2 m apart (cells of a 3 m grid, jittered), 5-40 m from the origin."""
    cells = np.array([(i, j, k) for i in range(-13, 14) for j in range(-13, 14) for k in range(-1, 2)
                      if 5 <= 3 * np.hypot(i, j) <= 40])
    pick = cells[rng.choice(len(cells), size=n, replace=False)]
    return pick * 3.0 + rng.uniform(-0.4, 0.4, (n, 3))


def scan_of(world: np.ndarray, pose: np.ndarray, frame: int, order: np.ndarray | None = None) -> Scan:
    """The world points seen from ``pose`` (sensor frame), in ``order``."""
    pts = (world - pose[:3, 3]) @ pose[:3, :3]  # inv(pose) applied to each point
    if order is not None:
        pts = pts[order]
    out = np.zeros((len(pts), 4), np.float32)
    out[:, :3] = pts
    return Scan(out, pose=pose, frame=frame, sequence="00")


def probs(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(0.02, 0.98, (n, C)).astype(np.float32)


def fuser(**kw) -> BayesFuser:
    return BayesFuser(eps=EPS, output="logodds", pose="data", motion="ego", **kw)


def expected_step(l_prev: np.ndarray, xi: np.ndarray, clamp) -> np.ndarray:
    l0 = lo.prior_logodds("uniform", C)
    return lo.update(l_prev, xi.astype(np.float64), l0, eps=EPS, clamp=None if clamp == "none" else clamp)


seeds = st.integers(0, 2**32 - 1)
sizes = st.integers(2, 60)


@pytest.mark.parametrize("path", PATHS, ids=["numpy", "compiled"])
@settings(max_examples=25, deadline=None)
@given(seed=seeds, n=sizes)
def test_each_point_takes_its_own_history_through_motion_and_reordering(path, seed, n):
    rng = np.random.default_rng(seed)
    world = scene(rng, n)
    f = fuser(**path)
    l0 = lo.prior_logodds("uniform", C)
    order = [rng.permutation(n) for _ in range(3)]  # scan t lists world point order[t][j] as its j-th
    belief = None  # per world point
    for t in range(3):
        xi = probs(rng, n)
        out = f.update(scan_of(world, rigid(rng), t, order[t]), xi)
        prev = np.broadcast_to(l0, (n, C)) if belief is None else belief[order[t]]
        want = expected_step(prev, xi, path["clamp"])
        np.testing.assert_allclose(out, want, rtol=1e-4, atol=1e-4)
        belief = np.empty_like(want)
        belief[order[t]] = want


@pytest.mark.parametrize("path", PATHS, ids=["numpy", "compiled"])
@settings(max_examples=25, deadline=None)
@given(seed=seeds, n=sizes)
def test_reset_forgets(path, seed, n):
    rng = np.random.default_rng(seed)
    world = scene(rng, n)
    pose = rigid(rng)
    used = fuser(**path)
    for t in range(3):  # a history on exactly the points it sees after the reset
        used.update(scan_of(world, pose, t), probs(rng, n))
    used.reset()
    after = scan_of(world, rigid(rng), 3, rng.permutation(n))
    xi = probs(rng, n)
    np.testing.assert_array_equal(used.update(after, xi), fuser(**path).update(after, xi))


@pytest.mark.parametrize("path", PATHS, ids=["numpy", "compiled"])
@settings(max_examples=25, deadline=None)
@given(seed=seeds, n=sizes)
def test_permuting_the_points_of_a_scan_permutes_the_outputs(path, seed, n):
    rng = np.random.default_rng(seed)
    world = scene(rng, n)
    poses = [rigid(rng) for _ in range(3)]
    xis = [probs(rng, n) for _ in range(3)]
    a, b = fuser(**path), fuser(**path)
    for t in range(3):
        perm = rng.permutation(n)
        out_a = a.update(scan_of(world, poses[t], t), xis[t])
        out_b = b.update(scan_of(world, poses[t], t, perm), xis[t][perm])
        np.testing.assert_allclose(out_b, out_a[perm], rtol=1e-5, atol=1e-5)
