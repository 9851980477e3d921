"""Every bad input ends in one line naming the file and the fault, exit status 2, no traceback."""
from __future__ import annotations

import shutil
import warnings

import numpy as np
import pytest

import dtsbench
from dtsbench.cli import main
from dtsbench.datasets.io import NonFiniteWarning
from dtsbench.labels import IGNORE
from readers_fixtures import SEMKITTI, TRACKING, build_tracking, write_bin, write_label

needs_tracking = pytest.mark.skipif(not TRACKING.exists(), reason="shared KITTI tracking labels absent")


def run_inspect(capsys, path, *extra) -> str:
    """Run ``dtsbench inspect PATH``, check exit 2 and a one-line error; return that line."""
    rc = main(["inspect", str(path), *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    lines = [ln for ln in err.splitlines() if not ln.startswith("dtsbench: warning: ")]
    assert len(lines) == 1, err
    assert lines[0].startswith("dtsbench: error: ")
    assert "Traceback" not in err
    return lines[0]


def semantic_sequence(root, n_points=10, labels=True):
    seq = root / "sequences" / "00"
    pts = np.random.default_rng(0).normal(size=(n_points, 4)).astype(np.float32)
    write_bin(seq / "velodyne" / "000000.bin", pts)
    if labels:
        write_label(seq / "labels" / "000000.label", np.full(n_points, 10))
    return seq, pts


def test_bin_size_not_a_multiple_of_16(tmp_path, capsys):
    bad = tmp_path / "000000.bin"
    bad.write_bytes(np.zeros(9, dtype=np.float32).tobytes())  # 36 bytes
    line = run_inspect(capsys, tmp_path)
    assert str(bad) in line and "not a multiple of 16" in line


def test_corrupt_pcd(tmp_path, capsys):
    bad = tmp_path / "000000.pcd"
    bad.write_text("this is not a point cloud\n")
    line = run_inspect(capsys, tmp_path)
    assert str(bad) in line and "not a .pcd file" in line


def test_label_count_differs_from_scan(tmp_path, capsys):
    seq, _ = semantic_sequence(tmp_path, n_points=10)
    write_label(seq / "labels" / "000000.label", np.full(12, 10))
    line = run_inspect(capsys, tmp_path)
    assert str(seq / "labels" / "000000.label") in line
    assert "label file has 12 points, scan has 10" in line


@needs_tracking
def test_tracking_point_label_count_differs_from_scan(tmp_path, capsys):
    built = build_tracking(tmp_path, frames=1)
    path = built["split"] / "point_labels" / "0000" / "000000.label"
    write_label(path, np.zeros(3))
    line = run_inspect(capsys, tmp_path)
    assert str(path) in line and f"label file has 3 points, scan has {len(built['frames'][0]['points'])}" in line


@needs_tracking
def test_missing_tracking_calib(tmp_path, capsys):
    built = build_tracking(tmp_path, frames=1)
    calib = built["split"] / "calib" / "0000.txt"
    calib.unlink()
    line = run_inspect(capsys, tmp_path)
    assert str(calib) in line and "calibration file not found" in line


def test_missing_semantic_kitti_calib(tmp_path, capsys):
    seq, _ = semantic_sequence(tmp_path)
    (seq / "poses.txt").write_text(" ".join(["1", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1", "0"]) + "\n")
    line = run_inspect(capsys, tmp_path)
    assert str(seq / "calib.txt") in line and "not found" in line


@needs_tracking
def test_calib_without_a_needed_key(tmp_path, capsys):
    built = build_tracking(tmp_path, frames=1)
    calib = built["split"] / "calib" / "0000.txt"
    calib.write_text("\n".join(ln for ln in calib.read_text().splitlines() if not ln.startswith("Tr_imu")) + "\n")
    line = run_inspect(capsys, tmp_path)
    assert str(calib) in line and "Tr_imu_velo" in line


@needs_tracking
def test_missing_tracking_calib_folder(tmp_path, capsys):
    built = build_tracking(tmp_path, frames=1)
    shutil.rmtree(built["split"] / "calib")
    line = run_inspect(capsys, tmp_path)
    assert str(built["split"] / "calib" / "0000.txt") in line and "calibration file not found" in line


@needs_tracking
def test_missing_label_file_of_a_labelled_split(tmp_path, capsys):
    built = build_tracking(tmp_path, frames=1)
    label = built["split"] / "label_02" / "0000.txt"
    label.unlink()
    line = run_inspect(capsys, tmp_path)
    assert str(label) in line and "label file not found" in line


@needs_tracking
def test_missing_oxts_of_a_labelled_split(tmp_path, capsys):
    built = build_tracking(tmp_path, frames=1)
    oxts = built["split"] / "oxts" / "0000.txt"
    oxts.unlink()
    line = run_inspect(capsys, tmp_path)
    assert str(oxts) in line and "oxts file not found" in line


@needs_tracking
def test_label_line_with_wrong_field_count(tmp_path, capsys):
    built = build_tracking(tmp_path, frames=1)
    label = built["split"] / "label_02" / "0000.txt"
    lines = label.read_text().splitlines()
    lines[2] = " ".join(lines[2].split()[:-1])  # 16 fields
    label.write_text("\n".join(lines) + "\n")
    line = run_inspect(capsys, tmp_path)
    assert str(label) in line and "line 3: 16 fields, expected 17" in line


@needs_tracking
def test_label_line_with_unknown_type(tmp_path, capsys):
    built = build_tracking(tmp_path, frames=1)
    label = built["split"] / "label_02" / "0000.txt"
    lines = label.read_text().splitlines()
    f = lines[0].split()
    f[2] = "Spaceship"
    lines[0] = " ".join(f)
    label.write_text("\n".join(lines) + "\n")
    line = run_inspect(capsys, tmp_path)
    assert str(label) in line and "line 1: unknown object type 'Spaceship'" in line


@needs_tracking
def test_oxts_line_too_short(tmp_path, capsys):
    built = build_tracking(tmp_path, frames=2)
    oxts = built["split"] / "oxts" / "0000.txt"
    lines = oxts.read_text().splitlines()
    lines[1] = "49.0 8.4"
    oxts.write_text("\n".join(lines) + "\n")
    line = run_inspect(capsys, tmp_path)
    assert str(oxts) in line and "line 2: 2 fields" in line


def test_nan_and_inf_coordinates_are_dropped_with_a_warning_labels_aligned(tmp_path, capsys):
    seq, pts = semantic_sequence(tmp_path, n_points=10, labels=False)
    pts[2, 0] = np.nan
    pts[7, 2] = np.inf
    pts[4, 3] = np.nan  # intensity only: kept, as 0
    write_bin(seq / "velodyne" / "000000.bin", pts)
    raw = np.array([40, 44, 48, 49, 50, 51, 70, 71, 72, 80])  # distinct classes, so alignment shows
    write_label(seq / "labels" / "000000.label", raw)
    ds = dtsbench.open_dataset(tmp_path, classes="semantic-kitti-19")
    with pytest.warns(NonFiniteWarning, match="000000.bin: dropped 2 of 10 points"):
        f = ds.sequence("00").frame(0)
    keep = np.array([i not in (2, 7) for i in range(10)])
    assert len(f.scan) == 8
    assert np.array_equal(f.scan.points[:, :3], pts[keep, :3])
    assert f.scan.points[3, 3] == 0.0  # the point whose intensity was NaN
    names = ds.classes.names
    want = [names.index(n) for n in ("road", "parking", "other-ground", "building", "fence", "vegetation", "terrain", "pole")]
    assert f.labels.tolist() == want
    # Through the CLI: a warning, exit 0, and the scan counted with 8 points.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NonFiniteWarning)
        assert main(["inspect", str(tmp_path), "--json"]) == 0
    assert '"max": 8' in capsys.readouterr().out


def test_empty_folder(tmp_path, capsys):
    line = run_inspect(capsys, tmp_path)
    assert str(tmp_path) in line and "the folder is empty" in line


def test_folder_in_no_known_layout(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("hello")
    (tmp_path / "images").mkdir()
    line = run_inspect(capsys, tmp_path)
    assert str(tmp_path) in line and "no known data set layout; looked for:" in line
    for fmt in ("kitti_tracking", "semantic_kitti", "squeezeseg", "folder"):
        assert fmt in line
    assert "velodyne/SSSS" in line and "sequences/NN/velodyne" in line and ".npy" in line


def test_path_that_does_not_exist(tmp_path, capsys):
    line = run_inspect(capsys, tmp_path / "nope")
    assert str(tmp_path / "nope") in line and "no such file or folder" in line


def test_squeezeseg_array_of_the_wrong_shape(tmp_path, capsys):
    path = tmp_path / "2011_09_26_0001_0000000000.npy"
    np.save(path, np.zeros((64, 512, 5), dtype=np.float32))
    line = run_inspect(capsys, tmp_path)
    assert str(path) in line and "(64, 512, 5)" in line


def test_squeezeseg_unknown_label_value(tmp_path, capsys):
    path = tmp_path / "2011_09_26_0001_0000000000.npy"
    img = np.zeros((64, 512, 6), dtype=np.float32)
    img[0, 0] = [1, 0, 0, 0, 1, 9]
    np.save(path, img)
    line = run_inspect(capsys, tmp_path)
    assert str(path) in line and "label value 9.0" in line


def test_unknown_class_set(tmp_path, capsys):
    semantic_sequence(tmp_path)
    line = run_inspect(capsys, tmp_path, "--classes", "nonsense")
    assert "nonsense" in line and "semantic-kitti-19" in line


@pytest.mark.skipif(not SEMKITTI.exists(), reason="shared SemanticKITTI files absent")
def test_poses_file_shorter_than_the_scans(tmp_path, capsys):
    seq = tmp_path / "sequences" / "00"
    shutil.copytree(SEMKITTI / "sequences" / "00" / "velodyne", seq / "velodyne")
    shutil.copy(SEMKITTI / "sequences" / "00" / "calib.txt", seq / "calib.txt")
    lines = (SEMKITTI / "sequences" / "00" / "poses.txt").read_text().splitlines()[:4]
    (seq / "poses.txt").write_text("\n".join(lines) + "\n")
    line = run_inspect(capsys, tmp_path)
    assert str(seq / "poses.txt") in line and "has 4 poses, the scans go up to frame 9" in line


def test_ignore_value_stays_the_one_ignore_id():
    assert IGNORE == -1
