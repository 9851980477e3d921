"""Readers on real KITTI files (../shared/data) and on tiny folders built from real calib and labels."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import dtsbench
from dtsbench.datasets.calib import read_calib_file, read_odometry_calib, read_tracking_calib
from dtsbench.datasets.kitti_tracking import KittiTrackingDataset, box_labels, read_label_02
from dtsbench.datasets.oxts import EARTH_RADIUS, imu_poses, read_oxts
from dtsbench.datasets.semantic_kitti import label_lut
from dtsbench.labels import IGNORE, OBJECTS, SEMANTIC_KITTI_19, get_class_set
from dtsbench.projection import project
from readers_fixtures import (RAW, REAL_CALIB, SEMKITTI, TRACKING, build_tracking, format_tracking_calib, write_bin,
                              write_label, write_npy_scan)

needs_semkitti = pytest.mark.skipif(not SEMKITTI.exists(), reason="shared SemanticKITTI files absent")
needs_tracking = pytest.mark.skipif(not TRACKING.exists(), reason="shared KITTI tracking labels absent")
needs_raw = pytest.mark.skipif(not RAW.exists(), reason="shared raw KITTI scans absent")


# --- SemanticKITTI (real) -------------------------------------------------------------------


@needs_semkitti
def test_semantic_kitti_counts_equal_file_size_over_16():
    ds = dtsbench.open_dataset(SEMKITTI)
    assert ds.format == "semantic_kitti" and ds.sequences == ["00"]
    seq = ds.sequence("00")
    assert len(seq) == 10 and seq.has_labels
    files = sorted((SEMKITTI / "sequences" / "00" / "velodyne").glob("*.bin"))
    for i, f in enumerate(seq.frames()):
        assert len(f.scan) == files[i].stat().st_size // 16
        assert f.scan.frame == i and f.scan.sequence == "00"
        assert f.scan.points.dtype == np.float32


@needs_semkitti
def test_semantic_kitti_first_three_labelled_rest_not():
    seq = dtsbench.open_dataset(SEMKITTI).sequence("00")
    labelled = [f.labels is not None for f in seq.frames()]
    assert labelled == [True] * 3 + [False] * 7


@needs_semkitti
def test_semantic_kitti_objects_where_the_source_says():
    # SOURCE.md: 13 cars and 1 moving motorcyclist, instances consistent over the three frames.
    seq = dtsbench.open_dataset(SEMKITTI).sequence("00")
    car_sets = []
    for i in range(3):
        f = seq.frame(i)
        assert f.labels.dtype == np.int64 and f.instances.dtype == np.int64
        car_ids = set(np.unique(f.instances[f.labels == OBJECTS.index("car")]).tolist()) - {0}
        car_sets.append(car_ids)
        assert (f.labels == OBJECTS.index("cyclist")).sum() > 20  # the moving motorcyclist
        assert (f.labels == OBJECTS.index("pedestrian")).sum() == 0
        assert (f.labels == OBJECTS.index("background")).mean() > 0.8
    assert len(car_sets[0]) == 13
    assert car_sets[0] == car_sets[1] == car_sets[2]


@needs_semkitti
def test_semantic_kitti_19_classes():
    ds = dtsbench.open_dataset(SEMKITTI, classes="semantic-kitti-19")
    assert ds.classes is get_class_set("semantic-kitti-19")
    assert len(ds.classes) == 19 and ds.classes.names[0] == "car" and ds.classes.names[-1] == "traffic-sign"
    f = ds.sequence("00").frame(0)
    raw = np.fromfile(SEMKITTI / "sequences" / "00" / "labels" / "000000.label", dtype=np.uint32) & 0xFFFF
    assert (f.labels[raw == 40] == ds.classes.index("road")).all()
    assert (f.labels[raw == 10] == ds.classes.index("car")).all()
    assert (f.labels[raw == 255] == ds.classes.index("motorcyclist")).all()  # moving -> static
    assert (f.labels[raw == 0] == IGNORE).all()
    assert f.labels.min() >= IGNORE and f.labels.max() < 19


def test_semantic_kitti_label_maps():
    lut19, lut_obj = label_lut("semantic-kitti-19"), label_lut("objects")
    assert SEMANTIC_KITTI_19.names == (
        "car", "bicycle", "motorcycle", "truck", "other-vehicle", "person", "bicyclist", "motorcyclist",
        "road", "parking", "sidewalk", "other-ground", "building", "fence", "vegetation", "trunk",
        "terrain", "pole", "traffic-sign",
    )
    assert lut19[252] == lut19[10] == 0  # moving-car -> car
    assert lut19[52] == IGNORE and lut19[1] == IGNORE and lut19[12345] == IGNORE
    assert lut_obj[30] == lut_obj[254] == OBJECTS.index("pedestrian")
    assert lut_obj[31] == lut_obj[32] == lut_obj[253] == lut_obj[255] == OBJECTS.index("cyclist")
    assert lut_obj[11] == lut_obj[15] == lut_obj[40] == lut_obj[18] == OBJECTS.index("background")
    assert lut_obj[0] == IGNORE


@needs_semkitti
def test_semantic_kitti_poses_are_plausible_steps():
    seq = dtsbench.open_dataset(SEMKITTI).sequence("00")
    poses = np.stack([seq.frame(i).scan.pose for i in range(len(seq))])
    times = np.array([seq.frame(i).scan.timestamp for i in range(len(seq))])
    assert np.allclose(poses[0], np.eye(4))
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert (steps > 0.1).all() and (steps < 2.0).all()
    assert np.allclose(np.diff(times), 0.1, atol=0.01) and times[0] == 0.0
    # The car drives forward: +x of the velodyne frame.
    assert poses[-1, 0, 3] > 5
    R = poses[:, :3, :3]
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-6)


@needs_semkitti
def test_semantic_kitti_micro_fixture(recwarn):
    micro = SEMKITTI.parent / "semantickitti-micro"
    f = dtsbench.open_dataset(micro).sequence("00").frame(0)
    raw = np.fromfile(micro / "sequences" / "00" / "labels" / "000000.label", dtype=np.uint32)
    assert len(f.scan) == 50 == len(raw)
    assert (f.labels[(raw & 0xFFFF) == 0] == IGNORE).all()
    assert np.allclose(f.scan.pose, np.eye(4))  # no poses.txt: identity, with a warning
    assert any("poses.txt" in str(w.message) for w in recwarn)


@needs_semkitti
def test_semantic_kitti_single_sequence_root_and_sequences_root():
    a = dtsbench.open_dataset(SEMKITTI / "sequences")
    b = dtsbench.open_dataset(SEMKITTI / "sequences" / "00")
    assert a.sequences == b.sequences == ["00"]
    assert len(b.sequence("00")) == 10


# --- KITTI tracking (real label_02 / calib) ---------------------------------------------------


@needs_tracking
def test_all_real_calib_files_parse_in_both_spellings(tmp_path):
    files = sorted((TRACKING / "training" / "calib").glob("*.txt")) + sorted((TRACKING / "testing" / "calib").glob("*.txt"))
    assert len(files) >= 21 + 21
    for path in files:
        c = read_tracking_calib(path)
        R = c.velo_to_rect[:3, :3]
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-4)
        # velodyne +x (forward) is camera +z
        assert (c.velo_to_rect[:3, :3] @ [1, 0, 0])[2] > 0.99
    c = read_tracking_calib(files[0])
    tracking_spelling = tmp_path / "calib.txt"
    tracking_spelling.write_text(format_tracking_calib(c))
    assert "R_rect " in tracking_spelling.read_text() and "Tr_imu_velo " in tracking_spelling.read_text()
    c2 = read_tracking_calib(tracking_spelling)
    for k in ("P2", "R_rect", "Tr_velo_cam", "Tr_imu_velo"):
        assert np.array_equal(getattr(c, k), getattr(c2, k))
    assert set(read_calib_file(files[0])) >= {"P0", "P1", "P2", "P3", "R_rect", "Tr_velo_cam", "Tr_imu_velo"}


@needs_tracking
def test_all_real_label_02_files_parse():
    files = sorted((TRACKING / "training" / "label_02").glob("*.txt"))
    assert len(files) == 21
    seen_types = set()
    for path in files:
        boxes = read_label_02(path)
        assert boxes and min(boxes) >= 0
        for b in boxes.values():
            assert b.dims.shape == (len(b), 3) and b.loc.shape == (len(b), 3)
        seen_types |= {ln.split()[2] for ln in path.read_text().splitlines() if ln.strip()}
    assert seen_types >= {"Car", "Van", "Truck", "Pedestrian", "Person", "Cyclist", "Tram", "Misc", "DontCare"}
    b0 = read_label_02(files[0])
    # SOURCE.md: sequence 0000 covers frames 0-153 with 15 tracks.
    assert min(b0) == 0 and max(b0) == 153
    tracks = set(np.concatenate([b.track for b in b0.values()]).tolist()) - {-1}
    assert len(tracks) == 15
    # Frame 0: a Van (ignore), a Cyclist, a Pedestrian and two DontCare regions.
    f0 = b0[0]
    assert sorted(f0.cls.tolist()) == sorted([IGNORE, IGNORE, IGNORE, OBJECTS.index("cyclist"), OBJECTS.index("pedestrian")])
    assert f0.dontcare.sum() == 2


@needs_tracking
def test_tracking_box_labels_from_real_boxes(tmp_path):
    built = build_tracking(tmp_path, frames=3)
    ds = dtsbench.open_dataset(tmp_path)
    assert isinstance(ds, KittiTrackingDataset) and ds.split == "training" and ds.sequences == ["0000"]
    seq = ds.sequence("0000")
    assert len(seq) == 3 and seq.has_labels
    for i, f in enumerate(seq.frames()):
        want = built["frames"][i]
        assert np.array_equal(f.scan.points, want["points"])
        assert np.array_equal(f.labels, want["expected"])
        # The cyclist and the pedestrian of the real labels are both found in every frame.
        assert (f.labels == OBJECTS.index("cyclist")).sum() > 20
        assert (f.labels == OBJECTS.index("pedestrian")).sum() > 20
        # Instances are track id + 1 inside boxes.
        assert set(np.unique(f.instances[f.labels == OBJECTS.index("cyclist")]).tolist()) == {2}
        assert f.scan.timestamp == pytest.approx(0.1 * i)


@needs_tracking
def test_tracking_poses_follow_the_oxts(tmp_path):
    built = build_tracking(tmp_path, frames=4)
    seq = dtsbench.open_dataset(tmp_path).sequence("0000")
    calib = built["calib"]
    T_imu = built["T_imu"]
    T_wv = T_imu @ np.linalg.inv(calib.Tr_imu_velo)
    want = np.linalg.inv(T_wv[0]) @ T_wv
    got = np.stack([seq.frame(i).scan.pose for i in range(4)])
    assert np.allclose(got, want, atol=1e-6)
    assert np.allclose(got[0], np.eye(4))
    steps = np.linalg.norm(np.diff(got[:, :3, 3], axis=0), axis=1)
    assert (steps < 2.0).all() and (steps > 0.5).all()


def test_oxts_mercator_matches_the_devkit_formula(tmp_path):
    lat, lon, alt = 49.011, 8.422, 112.0
    lines = [f"{lat} {lon} {alt} 0.01 -0.02 1.2" + " 0" * 24, f"{lat + 1e-5} {lon + 2e-5} {alt + 0.1} 0.0 0.0 1.3" + " 0" * 24]
    path = tmp_path / "oxts.txt"
    path.write_text("\n".join(lines) + "\n")
    rows = read_oxts(path)
    assert rows.shape == (2, 30)
    T = imu_poses(rows)
    s = np.cos(lat * np.pi / 180)
    assert T[1, 0, 3] == pytest.approx(s * EARTH_RADIUS * (lon + 2e-5) * np.pi / 180)
    assert T[1, 1, 3] == pytest.approx(s * EARTH_RADIUS * np.log(np.tan((90 + lat + 1e-5) * np.pi / 360)))
    assert T[1, 2, 3] == pytest.approx(alt + 0.1)
    # rotation Rz(yaw) Ry(pitch) Rx(roll)
    r, p, y = 0.01, -0.02, 1.2
    Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    assert np.allclose(T[0, :3, :3], Rz @ Ry @ Rx)
    # about 1.46 m east and 1.11 m north between the two fixes
    d = T[1, :3, 3] - T[0, :3, 3]
    assert d[0] == pytest.approx(1.46, abs=0.02) and d[1] == pytest.approx(1.11, abs=0.02)


@needs_tracking
def test_tracking_point_labels_side_file_wins_but_fov_still_applies(tmp_path):
    built = build_tracking(tmp_path, frames=2)
    split = built["split"]
    pts = built["frames"][1]["points"]
    n = len(pts)
    cls = np.full(n, 1, dtype=np.int64)  # "car" everywhere
    cls[:5] = -1  # -> 0xFFFF ignore
    inst = np.arange(n) % 7
    write_label(split / "point_labels" / "0000" / "000001.label", cls, inst)
    seq = dtsbench.open_dataset(tmp_path).sequence("0000")
    f0, f1 = seq.frame(0), seq.frame(1)
    assert np.array_equal(f0.labels, built["frames"][0]["expected"])  # frame 0 still from boxes
    fov = built["frames"][1]["in_fov"]
    assert (f1.labels[:5] == IGNORE).all()
    assert (f1.labels[5:][fov[5:]] == 1).all()
    assert (f1.labels[~fov] == IGNORE).all()
    assert np.array_equal(f1.instances, inst)


@needs_tracking
def test_tracking_split_folder_and_testing_split(tmp_path):
    build_tracking(tmp_path, frames=2)
    direct = dtsbench.open_dataset(tmp_path / "training")
    assert direct.sequences == ["0000"] and direct.labelled
    testing = tmp_path / "testing"
    shutil.copytree(tmp_path / "training" / "velodyne", testing / "velodyne")
    shutil.copytree(tmp_path / "training" / "calib", testing / "calib")
    ds = KittiTrackingDataset(tmp_path, split="testing")
    assert not ds.labelled
    with pytest.warns(UserWarning, match="oxts"):
        seq = ds.sequence("0000")
    assert not seq.has_labels
    f = seq.frame(1)
    assert f.labels is None and np.allclose(f.scan.pose, np.eye(4))


@needs_tracking
def test_box_labels_behind_the_camera_and_in_dontcare_regions_are_ignored():
    calib = read_tracking_calib(REAL_CALIB)
    boxes = read_label_02(TRACKING / "training" / "label_02" / "0000.txt")[0]
    # A point on the ray through the middle of DontCare region 1 (u 219-245, v 188-218) at 30 m.
    u, v, depth = 232.0, 203.0, 30.0
    P = calib.P2
    rect = np.array([(u * depth - P[0, 2] * depth - P[0, 3]) / P[0, 0], (v * depth - P[1, 2] * depth - P[1, 3]) / P[1, 1], depth])
    Vinv = np.linalg.inv(calib.velo_to_rect)
    xyz = np.array([Vinv[:3, :3] @ rect + Vinv[:3, 3], [-10.0, 0.0, 0.0], [10.0, -2.0, -1.6]])
    labels, _ = box_labels(xyz, boxes, calib)
    assert labels.tolist() == [IGNORE, IGNORE, 0]
    labels, _ = box_labels(xyz, boxes, calib, dontcare_regions=False)
    assert labels.tolist() == [0, IGNORE, 0]


# --- SqueezeSeg (made from a real scan) -------------------------------------------------------


@needs_semkitti
def test_squeezeseg_npy_from_a_real_scan(tmp_path):
    f = dtsbench.open_dataset(SEMKITTI).sequence("00").frame(0)
    proj = project(f.scan.points, "squeezeseg")
    lab = proj.scatter(np.where(f.labels < 0, 0, f.labels), fill=0)
    image = np.concatenate([proj.image, lab[..., None].astype(np.float32)], axis=2)
    assert image.shape == (64, 512, 6)
    for frame in (12, 3, 7):
        write_npy_scan(tmp_path / f"2011_09_26_0001_{frame:010d}.npy", image)
    write_npy_scan(tmp_path / "2011_09_26_0002_0000000000.npy", image)
    ds = dtsbench.open_dataset(tmp_path)
    assert ds.format == "squeezeseg"
    assert ds.sequences == ["2011_09_26_0001", "2011_09_26_0002"]
    seq = ds.sequence("2011_09_26_0001")
    assert [seq.frame(i).scan.frame for i in range(len(seq))] == [3, 7, 12]
    g = seq.frame(0)
    valid = proj.mask.reshape(-1)
    assert len(g.scan) == valid.sum()
    assert np.array_equal(g.scan.points, proj.image.reshape(-1, 5)[valid, :4])
    assert np.array_equal(g.labels, lab.reshape(-1)[valid])
    assert (g.labels == OBJECTS.index("car")).sum() > 100
    assert np.allclose(g.scan.pose, np.eye(4))


def test_squeezeseg_lidar_2d_subfolder(tmp_path):

    image = np.zeros((64, 512, 6), dtype=np.float32)
    image[10, 20] = [5, 1, 0, 0.5, np.sqrt(26), 2]
    write_npy_scan(tmp_path / "lidar_2d" / "2011_09_26_0005_0000000001.npy", image)
    f = dtsbench.open_dataset(tmp_path).sequence("2011_09_26_0005").frame(0)
    assert f.scan.points.tolist() == [[5, 1, 0, 0.5]] and f.labels.tolist() == [2]


# --- plain folder (real raw scans) ------------------------------------------------------------


@needs_raw
def test_folder_of_real_raw_scans():
    ds = dtsbench.open_dataset(RAW)
    assert ds.format == "folder" and ds.sequences == ["data"]
    seq = ds.sequence("data")
    assert len(seq) == 5 and not seq.has_labels
    files = sorted(RAW.glob("*.bin"))
    for i, (scan, labels) in enumerate(seq):
        assert labels is None
        assert len(scan) == files[i].stat().st_size // 16
        assert np.allclose(scan.pose, np.eye(4))
        assert scan.frame == i
    # The KITTI raw layout above it is found too.
    top = dtsbench.open_dataset(RAW.parent.parent)
    assert top.format == "folder" and len(top.sequence(top.sequences[0])) == 5


def test_folder_velodyne_subfolder(tmp_path):
    pts = np.arange(32, dtype=np.float32).reshape(8, 4)
    write_bin(tmp_path / "velodyne" / "000003.bin", pts)
    write_bin(tmp_path / "velodyne" / "000001.bin", pts[:4])
    ds = dtsbench.open_dataset(tmp_path)
    seq = ds.sequence(ds.sequences[0])
    assert [seq.frame(i).scan.frame for i in range(2)] == [1, 3]
    assert np.array_equal(seq.frame(1).scan.points, pts)


# --- the CLI ---------------------------------------------------------------------------------


@needs_semkitti
def test_inspect_json_on_real_semantic_kitti(capsys):
    from dtsbench.cli import main

    assert main(["inspect", str(SEMKITTI), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["format"] == "semantic_kitti" and out["class_set"] == "objects"
    s = out["sequences"][0]
    assert s["id"] == "00" and s["scans"] == 10 and s["labelled_scans"] == 3
    assert s["points"]["min"] == 121357 and s["points"]["max"] == 124668
    assert out["labels"]["car"] > 10000 and out["labels"]["cyclist"] > 100
    assert sum(out["labels"].values()) == 124668 + 124605 + 124478


@needs_raw
def test_inspect_tables(capsys):
    from dtsbench.cli import main

    assert main(["inspect", str(RAW), "--max-frames", "2"]) == 0
    out = capsys.readouterr().out
    assert "folder" in out and "5 (2 read)" in out and "no labelled scans" in out


@needs_tracking
def test_inspect_tracking_folder(tmp_path, capsys):
    from dtsbench.cli import main

    build_tracking(tmp_path, frames=2)
    assert main(["inspect", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["format"] == "kitti_tracking"
    assert out["sequences"][0]["labelled_scans"] == 2
    assert out["labels"]["cyclist"] > 0 and out["labels"]["pedestrian"] > 0


def test_inspect_without_path_uses_the_embedded_benchmark(monkeypatch, tmp_path, capsys):
    from dtsbench.cli import main

    try:
        import dtsbench.sim.benchmark as bench
    except ImportError:
        assert main(["inspect"]) == 2
        assert "embedded benchmark" in capsys.readouterr().err
        return
    # Stand a small folder in for the generated benchmark (generating it is the simulator's tests' job).
    pts = np.ones((3, 4), dtype=np.float32)
    write_bin(tmp_path / "000000.bin", pts)
    calls = []

    def fake(name=bench.DEFAULT_BENCHMARK, split="test", progress=True):
        calls.append((name, split))
        return tmp_path

    monkeypatch.setattr(bench, "benchmark_path", fake)
    assert main(["inspect", "--json"]) == 0
    assert calls == [(bench.DEFAULT_BENCHMARK, "test")]
    assert json.loads(capsys.readouterr().out)["sequences"][0]["points"]["max"] == 3


@pytest.mark.slow
def test_box_labels_agree_with_the_simulators_exact_labels(tmp_path):
    """Reader and simulator share the KITTI conventions: labels derived from the label_02 boxes
    the simulator writes match its exact point labels (all but points inside a box that belong to
    something else, e.g. the ground under a car)."""
    writer = pytest.importorskip("dtsbench.sim.writer")
    from dtsbench.datasets.kitti_tracking import box_labels

    writer.write_sequence(tmp_path, "0000", 0, 2)
    seq = dtsbench.open_dataset(tmp_path).sequence("0000")
    agree = total = objects = 0
    for i in range(len(seq)):
        f = seq.frame(i)
        assert len(f.scan) == seq.scans[i].stat().st_size // 16
        derived, inst = box_labels(f.scan.points[:, :3], seq.boxes(f.scan.frame), seq.calib)
        agree += int((derived == f.labels).sum())
        total += len(derived)
        objects += int((f.labels > 0).sum())
        # every exact object point lies in a box of its class
        obj = f.labels > 0
        assert (derived[obj] == f.labels[obj]).mean() > 0.99
        assert (inst[obj] == f.instances[obj]).mean() > 0.99
    assert objects > 0 and agree / total > 0.99
    step = np.linalg.norm(seq.frame(1).scan.pose[:3, 3] - seq.frame(0).scan.pose[:3, 3])
    assert step < 2.0


@needs_semkitti
def test_odometry_calib_tr():
    Tr = read_odometry_calib(SEMKITTI / "sequences" / "00" / "calib.txt")
    assert Tr.shape == (4, 4) and Tr[0, 0] == 4.276802385584e-04 and Tr[0, 1] == -9.999672484946e-01
    assert np.allclose(Tr[:3, :3] @ Tr[:3, :3].T, np.eye(3), atol=1e-6)
    assert (Tr[:3, :3] @ [1.0, 0.0, 0.0])[2] > 0.99  # velodyne forward is camera depth


@settings(max_examples=40, deadline=None)
@given(
    st.floats(-20, 20), st.floats(-2, 3), st.floats(2, 60),             # box bottom centre x y z
    st.floats(0.5, 4), st.floats(0.4, 3), st.floats(0.4, 12),           # h w l
    st.floats(-np.pi, np.pi),                                           # rotation_y
    st.integers(0, 2**32 - 1),
)
def test_points_in_boxes_property(x, y, z, h, w, l, ry, seed):
    from dtsbench.datasets.kitti_tracking import Boxes, points_in_boxes

    rng = np.random.default_rng(seed)
    n = 200
    local = np.column_stack([rng.uniform(-0.48, 0.48, n) * l, -rng.uniform(0.02, 0.98, n) * h,
                             rng.uniform(-0.48, 0.48, n) * w])
    # outside: push one coordinate past a face by 2 % of the size or more
    out = local.copy()
    axis = rng.integers(0, 3, n)
    size = np.array([l, h, w])
    sign = rng.choice([-1.0, 1.0], n)
    out[np.arange(n), axis] = np.where(
        axis == 1,
        np.where(sign > 0, rng.uniform(0.02, 1, n) * h, -h - rng.uniform(0.02, 1, n) * h),
        sign * (0.52 + rng.uniform(0, 1, n)) * size[axis],
    )
    c, s = np.cos(ry), np.sin(ry)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # rotation about the camera y axis
    pts = np.concatenate([local, out]) @ R.T + [x, y, z]
    boxes = Boxes(cls=np.array([1]), track=np.array([0]), dontcare=np.array([False]),
                  box2d=np.zeros((1, 4)), dims=np.array([[h, w, l]]), loc=np.array([[x, y, z]]),
                  ry=np.array([ry]))
    pi, bi = points_in_boxes(pts, boxes)
    inside = np.zeros(2 * n, dtype=bool)
    inside[pi] = True
    assert inside[:n].all() and not inside[n:].any()
