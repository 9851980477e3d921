"""The simulator: sensor geometry, point counts, labels on the right objects, determinism, and the
KITTI files read back through the KITTI tracking reader (poses, labels, boxes)."""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

import dtsbench
from dtsbench.labels import IGNORE
from dtsbench.sim import actors as A
from dtsbench.sim import kitti_format as K
from dtsbench.sim.mesh import Material, merge, quad, rot_z
from dtsbench.sim.scene import CAR, SENSOR_HEIGHT
from dtsbench.sim.sensor import Lidar, hdl64e_elevations
from dtsbench.sim.writer import SequenceSimulator, sequence_seed, simulate
from readers_fixtures import poses_from_oxts


@pytest.fixture(scope="module")
def sim_frame():
    sim = SequenceSimulator(sequence_seed(5, 0), frames=2)
    return sim, sim.frame(0)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    simulate(out, sequences=1, frames=3, seed=11)
    return out


def _sha(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_elevations_span_the_hdl64e():
    el = hdl64e_elevations()
    assert el.shape == (64,) and np.all(np.diff(el) < 0)
    assert el[0] == pytest.approx(2.0) and el[-1] == pytest.approx(-24.8)
    # The upper block is denser than the lower one, as on the real sensor.
    assert np.diff(el[:32]).mean() > np.diff(el[32:]).mean()


def test_scan_has_64_rings_and_kitti_point_count(sim_frame):
    _, fr = sim_frame
    pts = fr.points
    assert pts.dtype == np.float32 and pts.shape[1] == 4
    assert 100_000 <= len(pts) <= 130_000
    r = np.linalg.norm(pts[:, :3].astype(np.float64), axis=1)
    pitch = np.degrees(np.arcsin(pts[:, 2] / r))
    # Cluster the pitches: a gap of more than 0.1 deg separates two beams.
    s = np.sort(pitch)
    rings = 1 + int(np.sum(np.diff(s) > 0.1))
    assert rings == 64
    assert r.max() <= 120.5 and r.min() >= 1.9
    assert 0.0 <= pts[:, 3].min() and pts[:, 3].max() <= 1.0


def _single_car_points(distance: float, seed: int = 0) -> int:
    ground = quad([[-200, -200, -SENSOR_HEIGHT], [200, -200, -SENSOR_HEIGHT], [200, 200, -SENSOR_HEIGHT],
                   [-200, 200, -SENSOR_HEIGHT]], Material(0.2))
    h, w, l = 1.5, 1.6, 3.9
    car = [p.transformed(rot_z(0.3), np.array([distance, 0.0, -SENSOR_HEIGHT])) for p in A.car_parts(h, w, l, 0.45, 0.5)]
    soup = merge([([ground], 0, 0), (car, CAR, 1)])
    sweep = Lidar().scan(soup, np.eye(4), np.random.default_rng(seed))
    return int(np.sum(sweep.classes == CAR))


def test_points_on_a_car_near_and_far():
    near, far = _single_car_points(10.0), _single_car_points(60.0)
    assert 300 <= near <= 5000, near
    assert 10 <= far <= 120, far


def test_every_car_point_lies_on_a_car(sim_frame):
    sim, fr = sim_frame
    geo = sim.scene.frame(0.0)
    world = fr.points[:, :3].astype(np.float64) @ fr.pose[:3, :3].T + fr.pose[:3, 3]
    car_pts = world[fr.classes == CAR]
    car_inst = fr.instances[fr.classes == CAR]
    assert len(car_pts) > 100
    assert np.all(car_inst > 0)
    for inst in np.unique(car_inst):
        bottom, yaw, (h, w, l) = geo.boxes[int(inst) - 1]
        assert geo.classes[int(inst) - 1] == CAR
        local = (car_pts[car_inst == inst] - bottom) @ rot_z(yaw)   # rows: R^T (p - c)
        tol = 0.1   # range noise (2 cm, a few sigma) along the ray
        assert np.all(np.abs(local[:, 0]) <= l / 2 + tol)
        assert np.all(np.abs(local[:, 1]) <= w / 2 + tol)
        assert np.all((local[:, 2] >= -tol) & (local[:, 2] <= h + tol))
    # And no background point lies deep inside a car's box.
    bg = world[fr.classes == 0]
    for track, (bottom, yaw, (h, w, l)) in geo.boxes.items():
        if geo.classes[track] != CAR:
            continue
        local = (bg - bottom) @ rot_z(yaw)
        inside = (np.abs(local[:, 0]) < l / 2 - 0.3) & (np.abs(local[:, 1]) < w / 2 - 0.3) & (local[:, 2] > 0.4) & (local[:, 2] < h - 0.3)
        assert not inside.any()


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    simulate(a, sequences=1, frames=2, seed=3)
    simulate(b, sequences=1, frames=2, seed=3)
    simulate(c, sequences=1, frames=2, seed=4)
    ha, hb, hc = _sha(a), _sha(b), _sha(c)
    assert ha == hb
    assert set(ha) == set(hc)
    assert ha["training/velodyne/0000/000000.bin"] != hc["training/velodyne/0000/000000.bin"]
    assert not [p for p in a.rglob("*") if p.name.endswith(".tmp")]


def test_files_have_kitti_formats(written):
    train = written / "training"
    calib = (train / "calib" / "0000.txt").read_text().splitlines()
    assert [ln.split()[0] for ln in calib] == ["P0:", "P1:", "P2:", "P3:", "R_rect", "Tr_velo_cam", "Tr_imu_velo"]
    oxts = (train / "oxts" / "0000.txt").read_text().splitlines()
    assert len(oxts) == 3 and all(len(ln.split()) == 30 for ln in oxts)
    labels = (train / "label_02" / "0000.txt").read_text().splitlines()
    assert labels
    for ln in labels:
        f = ln.split()
        assert len(f) == 17 and f[2] in ("Car", "Pedestrian", "Cyclist")
        assert 0 <= int(f[0]) < 3 and int(f[3]) in (0, 1, 2) and int(f[4]) in (0, 1, 2)
        x1, y1, x2, y2 = map(float, f[6:10])
        assert 0 <= x1 <= x2 <= 1241 and 0 <= y1 <= y2 <= 374
        assert -np.pi <= float(f[5]) <= np.pi and -np.pi <= float(f[16]) <= np.pi
    n = len(np.fromfile(train / "velodyne" / "0000" / "000000.bin", dtype="<f4")) // 4
    assert (train / "point_labels" / "0000" / "000000.label").stat().st_size == 4 * n


def test_reader_gives_back_poses_and_labels(written):
    ds = dtsbench.open_dataset(written)
    assert ds.format == "kitti_tracking" and ds.sequences == ["0000"]
    seq = ds.sequence("0000")
    assert len(seq) == 3
    sim = SequenceSimulator(sequence_seed(11, 0), frames=3)
    P0 = sim.scene.sensor_pose(0.0)
    for i in range(3):
        f = seq.frame(i)
        want = np.linalg.inv(P0) @ sim.scene.sensor_pose(i * 0.1)
        assert np.abs(f.scan.pose[:3, 3] - want[:3, 3]).max() < 1e-3
        dR = f.scan.pose[:3, :3].T @ want[:3, :3]
        assert np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)) < 1e-6
        assert f.scan.timestamp == pytest.approx(0.1 * i)
        ref = sim.frame(i) if i == 0 else None
        if ref is not None:
            np.testing.assert_array_equal(f.scan.points, ref.points)
            want_labels = np.where(ref.in_fov, ref.classes, IGNORE)
            np.testing.assert_array_equal(f.labels, want_labels)
            np.testing.assert_array_equal(f.instances, ref.instances)


def test_boxes_agree_with_exact_labels(written):
    """The label_02 boxes, turned into point labels by the reader, match the exact labels."""
    from dtsbench.datasets.kitti_tracking import box_labels

    seq = dtsbench.open_dataset(written).sequence("0000")
    f = seq.frame(0)
    from_boxes, _ = box_labels(f.scan.points[:, :3], seq.boxes(0), seq.calib, dontcare_regions=False)
    scored = f.labels > 0
    assert scored.sum() > 100
    agree = np.mean(from_boxes[scored] == f.labels[scored])
    assert agree > 0.95, agree


def test_pose_round_trip_through_oxts_reference():
    rng = np.random.default_rng(0)
    poses = []
    for k in range(5):
        T = np.eye(4)
        T[:3, :3] = rot_z(rng.uniform(-np.pi, np.pi))
        T[:3, 3] = rng.uniform(-300, 300, 3)
        poses.append(T)
    poses = np.asarray(poses)
    rec = K.oxts_records(poses, heading=0.7)
    text = K.oxts_text(rec)
    back = poses_from_oxts(np.array([[float(v) for v in ln.split()] for ln in text.splitlines()]))
    want = np.linalg.inv(poses[0]) @ poses
    # Not exact: KITTI's Tr_imu_velo is orthonormal only to ~1e-7 (7 printed digits).
    assert np.abs(back[:, :3, 3] - want[:, :3, 3]).max() < 1e-4
    assert np.abs(back[:, :3, :3] - want[:, :3, :3]).max() < 1e-6


def test_rolling_shutter_skews_the_scan_by_the_ego_motion():
    """A wall 10 m behind a sensor moving at 10 m/s along +x: the columns just left of straight
    back were fired 0.05 s before the stamp, those just right 0.05 s after, so the wall appears
    10 m/s x 0.1 s = 1 m apart across the seam; with no rolling shutter it does not."""
    from dtsbench.sim.mesh import box
    from dtsbench.sim.sensor import SensorModel

    wall = box((0.2, 40, 10), (-10.0, 0.0, 0.0), Material(0.5))
    soup = merge([([wall], 0, 0)])
    model = SensorModel(rolling_shutter=True)
    cols = model.column_times()
    poses = np.tile(np.eye(4), (len(cols), 1, 1))
    poses[:, 0, 3] = 10.0 * cols
    rng = np.random.default_rng(0)
    for shutter, gap in ((True, 1.0), (False, 0.0)):
        lid = Lidar(SensorModel(rolling_shutter=shutter, range_noise=0.0))
        sw = lid.scan(soup, np.eye(4), rng, column_poses=poses if shutter else None)
        p = sw.points
        near_back = (np.abs(p[:, 1]) < 0.3) & (p[:, 0] < 0)
        left = p[near_back & (p[:, 1] > 0), 0].mean()    # fired first (t - 0.05 s)
        right = p[near_back & (p[:, 1] < 0), 0].mean()   # fired last (t + 0.05 s)
        assert left - right == pytest.approx(gap, abs=0.05)


def test_version_3_differs_from_version_2_only_in_the_sensor():
    a = SequenceSimulator(sequence_seed(5, 0), frames=2, sim_version=2)
    b = SequenceSimulator(sequence_seed(5, 0), frames=2, sim_version=3)
    assert [x.dims for x in a.scene.actors] == [x.dims for x in b.scene.actors]
    fb = b.frame(1)
    assert 100_000 <= len(fb.points) <= 130_000
    assert not np.array_equal(a.frame(1).points[:1000], fb.points[:1000])
    with pytest.raises(dtsbench.errors.DtsbenchError, match="unknown simulator version"):
        SequenceSimulator(0, frames=1, sim_version=99)


def test_occlusion_counts_the_rays_an_object_would_get():
    """``rays_through`` counts the rays through a car whether or not something is in front, so
    hits / rays_through is the visible share that sets label_02's occluded level."""
    h, w, l = 1.5, 1.6, 3.9
    far = [p.transformed(np.eye(3), np.array([20.0, 0.0, -SENSOR_HEIGHT])) for p in A.car_parts(h, w, l, 0.45, 0.5)]
    near = [p.transformed(np.eye(3), np.array([10.0, 0.6, -SENSOR_HEIGHT])) for p in A.car_parts(h, w, l, 0.45, 0.5)]
    lid = Lidar()
    corners = K.box_corners_cam(np.zeros(3), -np.pi / 2, (h, w, l))   # heading along velodyne +x
    box_velo = np.column_stack([corners[:, 2] + 20.0, -corners[:, 0], -corners[:, 1] - SENSOR_HEIGHT])
    alone = merge([(far, CAR, 1)])
    both = merge([(far, CAR, 1), (near, CAR, 2)])
    hits_alone = np.sum(lid.scan(alone, np.eye(4), np.random.default_rng(0)).raw_instances == 1)
    hits_both = np.sum(lid.scan(both, np.eye(4), np.random.default_rng(0)).raw_instances == 1)
    through = lid.rays_through(both, np.eye(4), {1: box_velo})[1]
    assert through == lid.rays_through(alone, np.eye(4), {1: box_velo})[1] == hits_alone
    assert hits_both < 0.75 * through
