"""A scan written in each format and read back is identical (points, labels, instances, poses)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import dtsbench
from dtsbench.datasets.calib import TrackingCalib, read_tracking_calib
from dtsbench.datasets.io import read_label, read_points
from dtsbench.datasets.oxts import imu_poses, read_oxts, relative_to_first
from dtsbench.labels import IGNORE
from readers_fixtures import (REAL_CALIB, format_oxts, format_tracking_calib, imu_motion, oxts_from_poses, split_label,
                              write_bin, write_label, write_npy_scan, write_points)

needs_calib = pytest.mark.skipif(not REAL_CALIB.exists(), reason="shared KITTI calib files absent")

finite = st.floats(-200.0, 200.0, allow_nan=False, allow_infinity=False, width=32)
scans = st.integers(0, 200).flatmap(lambda n: arrays(np.float32, (n, 4), elements=finite))


def make_points(n: int = 500, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts = rng.normal(scale=20.0, size=(n, 4)).astype(np.float32)
    pts[:, 3] = rng.uniform(0, 1, n)
    return pts


@settings(max_examples=25, deadline=None)
@given(scans)
def test_bin_roundtrip(tmp_path_factory, pts):
    path = tmp_path_factory.mktemp("bin") / "000000.bin"
    write_bin(path, pts)
    assert path.stat().st_size == 16 * len(pts)
    back = read_points(path)
    assert back.dtype == np.float32 and np.array_equal(back, pts)


@pytest.mark.parametrize("suffix", [".pcd", ".ply"])
def test_open3d_roundtrip(tmp_path, suffix):
    pts = make_points()
    path = tmp_path / f"scan{suffix}"
    write_points(path, pts)
    back = read_points(path)
    assert back.dtype == np.float32 and np.array_equal(back, pts)


def test_label_roundtrip(tmp_path):
    rng = np.random.default_rng(1)
    cls = rng.integers(0, 260, 1000)
    cls[:10] = -1
    inst = rng.integers(0, 65536, 1000)
    write_label(tmp_path / "a.label", cls, inst)
    c, i = split_label(read_label(tmp_path / "a.label", 1000))
    assert np.array_equal(c[10:], cls[10:]) and (c[:10] == 0xFFFF).all()
    assert np.array_equal(i, inst)


def test_folder_reader_roundtrip_mixed_formats(tmp_path):
    scans = [make_points(300, seed=s) for s in range(3)]
    for k, (s, suffix) in enumerate(zip(scans, (".bin", ".pcd", ".ply"))):
        write_points(tmp_path / f"{k:06d}{suffix}", s)
    ds = dtsbench.open_dataset(tmp_path)
    assert ds.format == "folder"
    seq = ds.sequence(ds.sequences[0])
    assert len(seq) == 3
    for k in range(3):
        assert np.array_equal(seq.frame(k).scan.points, scans[k])


@needs_calib
def test_semantic_kitti_roundtrip(tmp_path):
    """Scans, raw labels, camera poses and calib written as SemanticKITTI come back as written."""
    calib = read_tracking_calib(REAL_CALIB)
    Tr = calib.velo_to_rect  # any rigid velodyne -> camera transform
    seq = tmp_path / "sequences" / "07"
    velo_poses = relative_to_first(imu_motion(3))
    cam_poses = Tr @ velo_poses @ np.linalg.inv(Tr)
    (seq).mkdir(parents=True)
    (seq / "calib.txt").write_text("Tr: " + " ".join(repr(float(v)) for v in Tr[:3].reshape(-1)) + "\n")
    (seq / "poses.txt").write_text(
        "\n".join(" ".join(repr(float(v)) for v in P[:3].reshape(-1)) for P in cam_poses) + "\n"
    )
    raw_ids = np.array([10, 30, 31, 32, 252, 40, 0, 99])
    written = []
    for k in range(3):
        pts = make_points(400, seed=k)
        raw = raw_ids[np.arange(400) % len(raw_ids)]
        inst = np.arange(400) % 5
        write_bin(seq / "velodyne" / f"{k:06d}.bin", pts)
        write_label(seq / "labels" / f"{k:06d}.label", raw, inst)
        written.append((pts, raw, inst))
    ds = dtsbench.open_dataset(tmp_path)
    s = ds.sequence("07")
    expected_obj = {10: 1, 30: 2, 31: 3, 32: 3, 252: 1, 40: 0, 0: IGNORE, 99: IGNORE}
    for k, f in enumerate(s.frames()):
        pts, raw, inst = written[k]
        assert np.array_equal(f.scan.points, pts)
        assert np.array_equal(f.labels, [expected_obj[r] for r in raw])
        assert np.array_equal(f.instances, inst)
        assert np.allclose(f.scan.pose, velo_poses[k], atol=1e-9)
        assert f.scan.timestamp == pytest.approx(0.1 * k)


@needs_calib
def test_kitti_tracking_roundtrip_with_point_labels(tmp_path):
    """A sequence written in the KITTI tracking layout with exact labels reads back identical."""
    split = tmp_path / "training"
    calib = read_tracking_calib(REAL_CALIB)
    (split / "calib").mkdir(parents=True)
    (split / "calib" / "0003.txt").write_text(format_tracking_calib(calib))  # tracking spelling
    (split / "label_02").mkdir()
    (split / "label_02" / "0003.txt").write_text("")
    T_imu = imu_motion(3, step=0.8)
    (split / "oxts").mkdir()
    (split / "oxts" / "0003.txt").write_text(format_oxts(oxts_from_poses(T_imu)))
    rng = np.random.default_rng(5)
    written = []
    for k in range(3):
        pts = make_points(600, seed=10 + k)
        pts[:, 0] = np.abs(pts[:, 0]) + 3.0  # in front of the car, mostly inside the camera's view
        cls = rng.integers(0, 4, 600)
        inst = rng.integers(0, 20, 600)
        write_bin(split / "velodyne" / "0003" / f"{k:06d}.bin", pts)
        write_label(split / "point_labels" / "0003" / f"{k:06d}.label", cls, inst)
        written.append((pts, cls, inst))
    seq = dtsbench.open_dataset(tmp_path).sequence("0003")
    T_wv = T_imu @ np.linalg.inv(calib.Tr_imu_velo)
    for k, f in enumerate(seq.frames()):
        pts, cls, inst = written[k]
        assert np.array_equal(f.scan.points, pts)
        rect = np.column_stack([pts[:, :3], np.ones(600)]) @ calib.velo_to_rect.T
        uvw = rect @ calib.P2.T
        u, v = uvw[:, 0] / uvw[:, 2], uvw[:, 1] / uvw[:, 2]
        seen = (uvw[:, 2] > 0) & (u >= 0) & (u < 1242) & (v >= 0) & (v < 375)
        assert seen.sum() > 50
        assert np.array_equal(f.labels[seen], cls[seen]) and (f.labels[~seen] == IGNORE).all()
        assert np.array_equal(f.instances, inst)
        assert np.allclose(f.scan.pose, np.linalg.inv(T_wv[0]) @ T_wv[k], atol=1e-6)


def test_squeezeseg_roundtrip(tmp_path):
    rng = np.random.default_rng(2)
    img = np.zeros((64, 512, 6), dtype=np.float32)
    valid = rng.uniform(size=(64, 512)) < 0.3
    n = int(valid.sum())
    img[valid, :4] = rng.normal(size=(n, 4))
    img[valid, 4] = rng.uniform(1, 80, n)
    img[valid, 5] = rng.integers(0, 4, n)
    write_npy_scan(tmp_path / "2011_09_26_0009_0000000004.npy", img)
    f = dtsbench.open_dataset(tmp_path).sequence("2011_09_26_0009").frame(0)
    assert np.array_equal(f.scan.points, img[valid][:, :4])
    assert np.array_equal(f.labels, img[valid][:, 5].astype(np.int64))
    assert f.scan.frame == 4


@needs_calib
def test_oxts_and_calib_text_roundtrip(tmp_path):
    T = imu_motion(20, step=1.3)
    path = tmp_path / "oxts.txt"
    path.write_text(format_oxts(oxts_from_poses(T)))
    back = imu_poses(read_oxts(path))
    assert np.allclose(relative_to_first(back), relative_to_first(T), atol=1e-6)
    calib = read_tracking_calib(REAL_CALIB)
    (tmp_path / "c.txt").write_text(format_tracking_calib(calib))
    again = read_tracking_calib(tmp_path / "c.txt")
    assert isinstance(again, TrackingCalib)
    assert np.array_equal(again.velo_to_rect, calib.velo_to_rect)
