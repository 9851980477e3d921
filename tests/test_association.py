"""Data association: self-matching under rigid motion, the gate, poses, ICP, object motion."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from dtsbench.fusers import association as A
from dtsbench.fusers.association import Associator, associate
from dtsbench.scan import Scan

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "semantickitti" / "sequences" / "00"


def match_points(prev_xyz, cur_xyz, *, gate=A.DEFAULT_GATE, method="projection", return_distance=False):
    """The association's search on point arrays already in one frame: (N_cur,) indices, -1 where
    none within ``gate``; with ``return_distance`` also the squared distances."""
    prev_xyz = np.asarray(prev_xyz, np.float32)
    px, py, pz = (np.ascontiguousarray(prev_xyz[:, k]) for k in range(3))
    match, d2 = A._match((px, py, pz), np.asarray(cur_xyz, np.float32), gate, method)
    return (match, d2) if return_distance else match


def _rot(yaw, pitch, roll):
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Rz @ Ry @ Rx


def _pose(yaw, pitch, roll, t):
    T = np.eye(4)
    T[:3, :3] = _rot(yaw, pitch, roll)
    T[:3, 3] = t
    return T


def _lidar_like(rng, n):
    """n points in a 5-50 m shell, elevations -25..+3 deg, as a LiDAR sees them."""
    r = rng.uniform(5, 50, n)
    yaw = rng.uniform(-np.pi, np.pi, n)
    el = np.radians(rng.uniform(-25, 3, n))
    xyz = np.stack([r * np.cos(el) * np.cos(yaw), r * np.cos(el) * np.sin(yaw), r * np.sin(el)], 1)
    return np.concatenate([xyz, rng.uniform(0, 1, (n, 1))], 1).astype(np.float32)


motions = st.tuples(
    st.floats(-np.pi, np.pi), st.floats(-0.05, 0.05), st.floats(-0.05, 0.05),
    st.tuples(*[st.floats(-3, 3)] * 2 + [st.floats(-0.3, 0.3)]),
)


def _assert_same_as_exact(match, d2, ref, ref_d2):
    """The same index as the exact search, or (a tie) a match at the same distance."""
    same = match == ref
    tie = (match >= 0) & (ref >= 0) & np.isclose(np.sqrt(d2), np.sqrt(ref_d2), rtol=0, atol=1e-6)
    bad = np.flatnonzero(~(same | tie))
    assert bad.size == 0, f"{bad.size} points differ, e.g. {bad[:5]}: {match[bad[:5]]} vs {ref[bad[:5]]}"


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), motions, motions, st.sampled_from(["kdtree", "projection", "fast"]))
def test_scan_matched_against_itself_under_rigid_motion_recovers_every_point(seed, m_prev, m_cur, method):
    rng = np.random.default_rng(seed)
    pts = _lidar_like(rng, 400)
    P_prev = _pose(m_prev[0], m_prev[1], m_prev[2], m_prev[3])
    P_cur = _pose(m_cur[0], m_cur[1], m_cur[2], m_cur[3])
    prev = Scan(pts, pose=P_prev)
    # the same world points, seen from the current sensor pose, in another order
    world = pts[:, :3].astype(np.float64) @ P_prev[:3, :3].T + P_prev[:3, 3]
    local = (world - P_cur[:3, 3]) @ P_cur[:3, :3]
    perm = rng.permutation(len(pts))
    cur_pts = np.concatenate([local[perm], pts[perm, 3:]], 1).astype(np.float32)
    cur = Scan(cur_pts, pose=P_cur)
    match = associate(prev, cur, method=method)
    np.testing.assert_array_equal(match, perm)


@settings(max_examples=40, deadline=None)
@given(st.floats(0.05, 3.0), st.floats(-np.pi, np.pi), st.floats(-1.0, 1.0),
       st.sampled_from(["kdtree", "projection", "fast"]))
def test_points_beyond_the_gate_are_unmatched(dist, az, el, method):
    gate = 0.5
    assume(abs(dist - gate) > 1e-3)
    # a sparse lattice (5 m apart): a point's own previous copy is its nearest previous point
    g = np.arange(-20, 21, 5.0)
    xyz = np.stack(np.meshgrid(g, g, [-1.0, 2.0]), -1).reshape(-1, 3)
    xyz = xyz[np.linalg.norm(xyz[:, :2], axis=1) > 3]
    shift = dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    prev = Scan(np.concatenate([xyz, np.zeros((len(xyz), 1))], 1))
    cur = Scan(np.concatenate([xyz + shift, np.zeros((len(xyz), 1))], 1))
    match, d2 = associate(prev, cur, gate=gate, method=method, return_distance=True)
    if dist > gate:
        assert (match == -1).all()
    else:
        np.testing.assert_array_equal(match, np.arange(len(xyz)))  # exact: every one is found
    assert (np.sqrt(d2[match >= 0]) <= gate + 1e-5).all()


def test_match_points_on_arrays_is_associate_without_poses():
    rng = np.random.default_rng(5)
    pts = _lidar_like(rng, 500)
    cur = pts.copy()
    cur[:, :3] += rng.normal(0, 0.05, (500, 3)).astype(np.float32)
    for method in A.METHODS:
        m, d2 = match_points(pts[:, :3], cur[:, :3], method=method, return_distance=True)
        np.testing.assert_array_equal(m, associate(Scan(pts), Scan(cur), method=method))
        assert np.isinf(d2[m < 0]).all() and (d2[m >= 0] <= A.DEFAULT_GATE ** 2 + 1e-6).all()


def test_relative_pose_convention():
    P_prev = _pose(0.3, 0, 0, [1, 2, 0])
    P_cur = _pose(-0.2, 0, 0, [4, -1, 0])
    T = A.relative_pose(Scan(np.zeros((1, 4)), pose=P_prev), Scan(np.zeros((1, 4)), pose=P_cur))
    p = np.array([3.0, -1.0, 0.5, 1.0])
    np.testing.assert_allclose(P_cur @ (T @ p), P_prev @ p)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 3000), st.integers(1, 3000),
       st.sampled_from([0.05, 0.3, 0.5, 2.0]), st.sampled_from(["lidar", "blob", "mixed"]))
def test_grid_search_equals_the_kdtree_on_random_clouds(seed, n_prev, n_cur, gate, kind):
    rng = np.random.default_rng(seed)

    def cloud(n):
        if kind == "lidar":
            return _lidar_like(rng, n)[:, :3]
        if kind == "blob":  # a dense blob anywhere, the sensor inside it or not
            return (rng.normal(0, rng.uniform(0.1, 5), (n, 3)) + rng.normal(0, 3, 3)).astype(np.float32)
        # LiDAR-like, plus points next to the sensor and above / below it (the poles)
        pts = _lidar_like(rng, n)[:, :3]
        k = max(1, n // 5)
        pts[:k] = rng.normal(0, 0.5, (k, 3))
        pts[k : 2 * k, :2] *= 1e-3
        return pts.astype(np.float32)

    prev, cur = cloud(n_prev), cloud(n_cur)
    cur[: n_cur // 2] = prev[rng.integers(0, n_prev, n_cur // 2)] + rng.normal(0, gate / 2, (n_cur // 2, 3))
    ref, ref_d2 = match_points(prev, cur, gate=gate, method="kdtree", return_distance=True)
    m, d2 = match_points(prev, cur, gate=gate, method="projection", return_distance=True)
    _assert_same_as_exact(m, d2, ref, ref_d2)
    _assert_fast_is_sound(*match_points(prev, cur, gate=gate, method="fast", return_distance=True),
                          ref, ref_d2, gate)


def _assert_fast_is_sound(match, d2, ref, ref_d2, gate):
    """The default (unproven) search: unmatched exactly where the exact search is, every match
    a real one within the gate and never nearer than the exact nearest neighbour."""
    np.testing.assert_array_equal(match >= 0, ref >= 0)
    ok = match >= 0
    assert np.all(d2[ok] <= np.float32(gate) ** 2 * (1 + 1e-6))
    assert np.all(np.sqrt(d2[ok]) >= np.sqrt(ref_d2[ok]) - 1e-6)


def test_projection_gate_is_inclusive_and_exact():
    prev = np.array([[10.0, 0, 0], [0, -20.0, 0], [0, 0, 0]], np.float32)
    gate = 0.5
    cur = np.array([[10.5, 0, 0], [0, np.nextafter(np.float32(-20.5), np.float32(-21)), 0],
                    [0.25, 0, 0], [0, 0, 0.5], [30, 0, 0]], np.float32)
    for method in ("fast", "projection", "kdtree"):
        m, d2 = match_points(prev, cur, gate=gate, method=method, return_distance=True)
        assert m.tolist() == [0, -1, 2, 2, -1], method  # exactly the gate: matched; beyond: not
        assert d2[0] == 0.25 and np.isinf(d2[[1, 4]]).all()


def test_projection_near_points_by_brute_force_and_by_the_kdtree_fallback(monkeypatch):
    from dtsbench.fusers import nn_search

    rng = np.random.default_rng(7)
    prev = rng.normal(0, 1.0, (2000, 3)).astype(np.float32)  # most within 4 gates of the sensor
    cur = (prev + rng.normal(0, 0.2, prev.shape)).astype(np.float32)
    ref, ref_d2 = match_points(prev, cur, method="kdtree", return_distance=True)
    m, d2 = match_points(prev, cur, method="projection", return_distance=True)
    _assert_same_as_exact(m, d2, ref, ref_d2)
    monkeypatch.setattr(nn_search, "BRUTE_LIMIT", 10)
    m, d2 = match_points(prev, cur, method="projection", return_distance=True)
    _assert_same_as_exact(m, d2, ref, ref_d2)


def test_polynomial_arctangent_is_within_the_angle_margin():
    from dtsbench.fusers.nn_search import ANGLE_MARGIN, _atan2

    ang = np.linspace(-np.pi, np.pi, 20001)
    for r in (1e-3, 1.0, 100.0):
        y, x = r * np.sin(ang), r * np.cos(ang)
        approx = np.array([_atan2(a, b) for a, b in zip(y, x)])
        err = np.abs(np.angle(np.exp(1j * (approx - np.arctan2(y, x)))))
        # the margin covers a binned point's error plus a query's
        assert err.max() < 1.2e-5 and 2 * err.max() < ANGLE_MARGIN / 2


def test_empty_scans_and_bad_arguments():
    empty = Scan(np.zeros((0, 4), np.float32))
    some = Scan(np.ones((3, 4), np.float32))
    for method in A.METHODS:
        assert associate(empty, some, method=method).tolist() == [-1, -1, -1]
        assert associate(some, empty, method=method).shape == (0,)
    for gone in ("magic", "window"):
        with pytest.raises(ValueError, match="method"):
            associate(some, some, method=gone)
        with pytest.raises(ValueError, match="method"):
            Associator(method=gone)
    with pytest.raises(ValueError, match="gate"):
        associate(some, some, gate=0)
    with pytest.raises(ValueError, match="pose"):
        Associator(pose="gps")


def test_associator_first_scan_is_unmatched_then_matches_the_previous_scan():
    rng = np.random.default_rng(3)
    pts = _lidar_like(rng, 300)
    a = Associator(pose="data")
    assert (a.step(Scan(pts)) == -1).all()
    np.testing.assert_array_equal(a.step(Scan(pts)), np.arange(300))
    a.reset()
    assert (a.step(Scan(pts)) == -1).all()


def _moving_box_scene(shift: float):
    """Ground, two walls and one car-sized box that moves ``shift`` metres sideways (along y)."""
    rng = np.random.default_rng(0)
    gx, gy = np.meshgrid(np.arange(-30, 30, 0.4), np.arange(-15, 15, 0.4))
    ground = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, -1.7)], 1)
    wx, wz = np.meshgrid(np.arange(-30, 30, 0.2), np.arange(-1.6, 3, 0.2))
    walls = np.concatenate([np.stack([wx.ravel(), np.full(wx.size, s), wz.ravel()], 1) for s in (-15.0, 15.0)])
    bx, by, bz = np.meshgrid(np.arange(0, 4, 0.1), np.arange(0, 1.8, 0.1), np.arange(0, 1.5, 0.1))
    box = np.stack([bx.ravel(), by.ravel(), bz.ravel()], 1)
    surface = (np.isclose(box, box.min(0)) | np.isclose(box, box.max(0))).any(1)
    box = box[surface] + np.array([8.0, 3.0, -1.6])

    def scan(dx):
        xyz = np.concatenate([ground, walls, box + [0, dx, 0]])
        xyz = xyz + rng.normal(0, 0.01, xyz.shape)
        inst = np.r_[np.zeros(len(ground) + len(walls), int), np.ones(len(box), int)]
        return Scan(np.concatenate([xyz, np.zeros((len(xyz), 1))], 1)), inst

    return scan(0.0), scan(shift)


def test_object_motion_compensation_matches_a_moving_car_to_itself():
    (prev, inst_p), (cur, inst_c) = _moving_box_scene(1.0)
    on_car = inst_c == 1
    same = {}
    for motion in ("ego", "object"):
        a = Associator(pose="data", motion=motion, method="kdtree")
        a.step(prev)
        m = a.step(cur)
        ok = m[on_car] >= 0
        same[motion] = float(np.mean(ok & (inst_p[np.maximum(m[on_car], 0)] == 1)))
        if motion == "object":
            assert a.last_objects.moved, "the moving box was not detected"
            moved_idx = np.concatenate([i for i, _ in a.last_objects.moved])
            assert (inst_p[moved_idx] == 1).mean() > 0.9  # it moved the car, not the walls
    assert same["ego"] < 0.6  # a metre away: the gate drops most of the car's old points
    assert same["object"] > 0.95


@pytest.mark.skipif(not DATA.is_dir(), reason="real KITTI scans not in ../shared/data")
def test_real_kitti_scans_exact_search_equals_kdtree_and_default_agrees_on_99_percent():
    calib = {k: np.array(v.split(), float) for k, v in
             (line.split(":", 1) for line in (DATA / "calib.txt").read_text().splitlines() if ":" in line)}
    Tr = np.eye(4)
    Tr[:3] = calib["Tr"].reshape(3, 4)
    poses = [np.linalg.inv(Tr) @ np.vstack([np.array(l.split(), float).reshape(3, 4), [0, 0, 0, 1]]) @ Tr
             for l in (DATA / "poses.txt").read_text().splitlines()[:2]]
    scans = [Scan(np.fromfile(DATA / "velodyne" / f"{i:06d}.bin", np.float32).reshape(-1, 4), pose=poses[i])
             for i in range(2)]
    labels = np.fromfile(DATA / "labels" / "000000.label", np.uint32) & 0xFFFF
    exact, exact_d2 = associate(*scans, method="kdtree", return_distance=True)
    grid, grid_d2 = associate(*scans, method="projection", return_distance=True)
    _assert_same_as_exact(grid, grid_d2, exact, exact_d2)
    fast, fast_d2 = associate(*scans, method="fast", return_distance=True)
    _assert_fast_is_sound(fast, fast_d2, exact, exact_d2, A.DEFAULT_GATE)
    tie = (fast >= 0) & np.isclose(np.sqrt(fast_d2), np.sqrt(exact_d2), rtol=0, atol=1e-6)
    assert np.mean((fast == exact) | tie) >= 0.99
    # the label it carries over is the exact match's label nearly always
    both = exact >= 0
    assert np.mean(labels[fast[both]] == labels[exact[both]]) > 0.995


@pytest.mark.skipif(not DATA.is_dir(), reason="real KITTI scans not in ../shared/data")
def test_icp_recovers_the_motion_between_real_scans():
    from dtsbench.fusers.association import estimate_relative_pose

    a = np.fromfile(DATA / "velodyne" / "000000.bin", np.float32).reshape(-1, 4)
    rng = np.random.default_rng(0)
    T_true = _pose(0.05, 0.0, 0.0, [0.9, -0.2, 0.02])
    b = (a[:, :3].astype(np.float64) @ T_true[:3, :3].T + T_true[:3, 3])
    b = b[rng.permutation(len(b))[: len(b) // 2]]  # a different sampling of the same scene
    T = estimate_relative_pose(a[:, :3], b)
    assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 0.05
    assert np.allclose(T[:3, :3], T_true[:3, :3], atol=5e-3)
    # and the Associator uses it when the data has no poses (every pose the identity)
    assoc = Associator(pose="auto", method="kdtree")
    assoc.step(Scan(a))
    assoc.step(Scan(np.concatenate([b, np.zeros((len(b), 1))], 1)))
    assert np.linalg.norm(assoc.last_T[:3, 3] - T_true[:3, 3]) < 0.05


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 5))
def test_batched_icp_recovers_each_clusters_own_motion(seed, k):
    """fit_cluster_motions fits every cluster at once; each gets its own rigid motion back, and a
    cluster that did not move stays at the identity, however close the others are."""
    from dtsbench.fusers.objects import fit_cluster_motions

    rng = np.random.default_rng(seed)
    P, Q, pc, qc, truth = [], [], [], [], []
    for c in range(k):
        box = rng.uniform([-2, -0.8, 0], [2, 0.8, 1.5], (300, 3)) + [6.0 * c, 0, 0]
        T = np.eye(4)
        if c > 0:  # cluster 0 is static
            yaw = rng.uniform(-0.1, 0.1)
            T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
            T[:2, 3] = rng.choice([-1, 1], 2) * rng.uniform(0.3, 1.0, 2)  # clearly moving
        centre = box.mean(0)
        moved = (box - centre) @ T[:3, :3].T + centre + T[:3, 3]
        P.append(box), Q.append(moved), pc.append(np.full(300, c)), qc.append(np.full(300, c))
        Tc = np.eye(4)  # the same motion about the origin
        Tc[:3, :3] = T[:3, :3]
        Tc[:3, 3] = centre + T[:3, 3] - T[:3, :3] @ centre
        truth.append(Tc)
    Tfit, before, after = fit_cluster_motions(np.concatenate(P), np.concatenate(pc), np.concatenate(Q),
                                              np.concatenate(qc), k, iterations=30)
    np.testing.assert_allclose(Tfit[0], np.eye(4), atol=1e-9)
    for c in range(1, k):
        moved = np.concatenate(P)[np.concatenate(pc) == c] @ Tfit[c][:3, :3].T + Tfit[c][:3, 3]
        assert np.abs(moved - Q[c]).max() < 0.05, (c, before[c], after[c])
        assert after[c] < 0.2 * before[c] + 1e-6


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 6), st.floats(0.05, 3.0), st.floats(0.05, 1.0))
def test_cluster_grid_is_the_exact_nearest_neighbour_within_each_cluster(seed, k, bound, cell):
    """_ClusterGrid (the ICP's neighbour search) answers like one cKDTree per cluster queried with
    distance_upper_bound: the same distances (strictly below the bound, else inf) and, where
    the nearest point is unique, the same index; never a point of another cluster. Whatever the
    grid's cell size; a seed (a point of the cluster to start from) changes nothing."""
    from scipy.spatial import cKDTree

    from dtsbench.fusers.objects import _ClusterGrid

    rng = np.random.default_rng(seed)
    sizes = rng.integers(0, 60, k)
    q_cid = np.repeat(np.arange(k), sizes)
    Q = rng.normal(0, 1.0, (q_cid.size, 3)) + np.repeat(rng.uniform(-4, 4, (k, 3)), sizes, 0)
    Q[: q_cid.size // 4] = np.round(Q[: q_cid.size // 4], 1)  # points on cell edges
    ids = rng.integers(0, k, 200)
    X = rng.normal(0, 2.0, (200, 3)) + rng.uniform(-4, 4, 3)
    grid = _ClusterGrid(Q, q_cid, k, cell=cell)
    d, j = grid.nearest(X, ids, bound)
    # seeds: a random point of the query's own cluster, or none (len(Q))
    first = np.concatenate([[0], np.cumsum(sizes)])
    seeds = np.where(sizes[ids] > 0, first[ids] + (rng.random(200) * sizes[ids]).astype(np.int64), len(Q))
    seeds[rng.random(200) < 0.3] = len(Q)
    ds_, js_ = grid.nearest(X, ids, bound, seeds)
    np.testing.assert_array_equal(ds_, d)
    np.testing.assert_array_equal(js_, j)
    # a query that is not a point, or far outside every grid, finds nothing and ends
    bad = np.array([[np.nan, 0, 0], [np.inf, 0, 0], [1e300, -1e300, 0]])
    db, jb = grid.nearest(bad, np.zeros(3, np.int64), bound)
    assert np.all(np.isinf(db)) and np.all(jb == len(Q))
    for c in range(k):
        rows = np.flatnonzero(ids == c)
        mine = np.flatnonzero(q_cid == c)
        if mine.size == 0:
            assert np.all(np.isinf(d[rows])) and np.all(j[rows] == len(Q))
            continue
        dd, jj = cKDTree(Q[mine]).query(X[rows], distance_upper_bound=bound)
        np.testing.assert_allclose(d[rows], dd, rtol=1e-12)
        hit = np.isfinite(dd)
        assert np.all(q_cid[j[rows][hit]] == c) and np.all(j[rows][~hit] == len(Q))
        assert np.all(d[rows][hit] < bound)
        # same point unless another one of the cluster lies at the same distance
        d_all = np.linalg.norm(Q[mine][None] - X[rows][hit][:, None], axis=2)
        unique = (np.sort(d_all, 1)[:, 1] > np.sort(d_all, 1)[:, 0]) if mine.size > 1 else np.ones(hit.sum(), bool)
        assert np.all(j[rows][hit][unique] == mine[jj[hit][unique]])


def test_like_bayes_associates_as_the_bayes_fuser_does_on_a_sim_sequence(tmp_path):
    """A fuser built on ``Associator.like_bayes()`` (the README's example) gets every scan's
    matches exactly as the Bayes fuser's own association; the plain ``Associator()`` (ego motion
    only) does not on the same moving scene."""
    import inspect

    from dtsbench.datasets.base import open_dataset
    from dtsbench.fusers.bayes import BayesFuser
    from dtsbench.sim.writer import simulate

    ds = open_dataset(simulate(tmp_path / "sim", sequences=1, frames=4, seed=5))
    bayes, user, ego = BayesFuser(), Associator.like_bayes(), Associator()
    defaults = inspect.signature(BayesFuser).parameters
    assert [getattr(user, k) for k in ("gate", "method", "pose", "motion")] == \
        [defaults[k].default for k in ("gate", "method", "pose", "motion")]
    seen, step = [], bayes.associator.step
    bayes.associator.step = lambda scan: seen.append(step(scan)) or seen[-1]
    moved = differs = False
    for scan, _ in ds.sequence(ds.sequences[0]):
        bayes.update(scan, np.full((len(scan), 4), 0.25, np.float32))
        np.testing.assert_array_equal(user.step(scan), seen[-1])
        moved |= bool(user.last_objects and user.last_objects.moved)
        differs |= not np.array_equal(ego.step(scan), seen[-1])
    assert len(seen) == 4 and moved and differs
