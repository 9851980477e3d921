"""The ROS bag reader (dtsbench.datasets.rosbag) on bags the tests write from the real KITTI scans.

The bags are written with rosbags' own writers into tmp_path (never kept): the first scans of
SemanticKITTI 00 with their poses as /tf (ROS 2 MCAP, ROS 2 sqlite3, ROS 1 .bag) and the raw KITTI
scans without /tf. They must read back bit for bit, and ``dtsbench evaluate`` on a bag must give
the labels it gives on the folder the scans came from.
"""
from __future__ import annotations

import shutil
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytest.importorskip("rosbags")

import dtsbench  # noqa: E402
from dtsbench.cli import main  # noqa: E402
from dtsbench.datasets.rosbag import write_bag  # noqa: E402
from dtsbench.datasets.rosbag_messages import (POINTFIELD_TYPES, Field, TfBuffer, decode_pointcloud2,  # noqa: E402
                                               matrix_to_quat, quat_to_matrix)
from readers_fixtures import RAW, SEMKITTI  # noqa: E402

needs_semkitti = pytest.mark.skipif(not SEMKITTI.exists(), reason="shared SemanticKITTI files absent")
needs_raw = pytest.mark.skipif(not RAW.exists(), reason="shared raw KITTI scans absent")

N_SEMKITTI = 4  # scans of SemanticKITTI 00 in the bags (3 labelled + 1)
STORAGES = ("mcap", "sqlite3", "ros1")


def bag_path(root: Path, name: str, storage: str) -> Path:
    """Where write_bag puts a bag: a ROS 2 bag folder, or a ROS 1 .bag file (one folder per storage)."""
    (root / storage).mkdir(exist_ok=True)
    return root / storage / (f"{name}.bag" if storage == "ros1" else name)


@pytest.fixture(scope="module")
def semkitti_frames():
    if not SEMKITTI.exists():
        pytest.skip("shared SemanticKITTI files absent")
    seq = dtsbench.open_dataset(SEMKITTI).sequence("00")
    return [seq.frame(i) for i in range(N_SEMKITTI)]


@pytest.fixture(scope="module")
def semkitti_bags(tmp_path_factory, semkitti_frames):
    root = tmp_path_factory.mktemp("semkitti_bags")
    return {s: write_bag(bag_path(root, "00", s), [f.scan for f in semkitti_frames], storage=s) for s in STORAGES}


@pytest.fixture(scope="module")
def raw_frames():
    if not RAW.exists():
        pytest.skip("shared raw KITTI scans absent")
    ds = dtsbench.open_dataset(RAW.parent.parent)  # the folder reader: velodyne_points/data/*.bin
    return list(ds.sequence(ds.sequences[0]).frames())


@pytest.fixture(scope="module")
def raw_bags(tmp_path_factory, raw_frames):
    root = tmp_path_factory.mktemp("raw_bags")
    return {s: write_bag(bag_path(root, "raw", s), [f.scan for f in raw_frames], storage=s, tf=False)
            for s in ("mcap", "ros1")}


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(a.view(np.uint32), b.view(np.uint32))


# --- reading back ------------------------------------------------------------------------------


@needs_semkitti
@pytest.mark.parametrize("storage", STORAGES)
def test_semantic_kitti_bag_reads_back_bit_for_bit(semkitti_bags, semkitti_frames, storage):
    ds = dtsbench.open_dataset(semkitti_bags[storage])
    assert ds.format == "rosbag" and ds.sequences == ["00"]
    seq = ds.sequence("00")
    assert len(seq) == N_SEMKITTI and not seq.has_labels
    for i, orig in enumerate(semkitti_frames):
        f = seq.frame(i)
        assert f.labels is None and f.instances is None
        assert same_bits(f.scan.points, orig.scan.points)  # x, y, z, reflectance: every bit
        assert f.scan.frame == i and f.scan.sequence == "00"
        # tf stores a quaternion: KITTI's 7-digit rotations come back as the nearest rotation
        np.testing.assert_allclose(f.scan.pose, orig.scan.pose, atol=2e-7, rtol=0)
        assert f.scan.timestamp == pytest.approx(orig.scan.timestamp, abs=1e-9)


@needs_raw
@pytest.mark.parametrize("storage", ("mcap", "ros1"))
def test_raw_kitti_bag_without_tf_reads_back_with_identity_poses(raw_bags, raw_frames, storage):
    seq = dtsbench.open_dataset(raw_bags[storage]).sequence("raw")
    assert len(seq) == len(raw_frames) == 5
    for i, orig in enumerate(raw_frames):
        f = seq.frame(i)
        assert same_bits(f.scan.points, orig.scan.points)
        assert np.array_equal(f.scan.pose, np.eye(4))


@needs_semkitti
def test_bare_mcap_file_folder_of_bags_and_format_by_name(semkitti_bags, tmp_path):
    mcap = next(semkitti_bags["mcap"].glob("*.mcap"))
    one = dtsbench.open_dataset(mcap)  # the storage file alone, without metadata.yaml
    assert one.format == "rosbag" and len(one.sequence(one.sequences[0])) == N_SEMKITTI
    shutil.copy(mcap, tmp_path / "drive_a.mcap")
    shutil.copy(semkitti_bags["ros1"], tmp_path / "drive_b.bag")
    shutil.copytree(semkitti_bags["sqlite3"], tmp_path / "drive_c")
    many = dtsbench.open_dataset(tmp_path)
    assert many.format == "rosbag" and many.sequences == ["drive_a", "drive_b", "drive_c"]
    a, b = many.sequence("drive_a").frame(2), many.sequence("drive_b").frame(2)
    assert same_bits(a.scan.points, b.scan.points)
    assert dtsbench.open_dataset(semkitti_bags["ros1"], format="rosbag").format == "rosbag"
    db3 = next(semkitti_bags["sqlite3"].glob("*.db3"))  # the sqlite3 storage file alone
    f = dtsbench.open_dataset(db3).sequence(db3.stem).frame(3)
    assert same_bits(f.scan.points, many.sequence("drive_c").frame(3).scan.points)


@needs_semkitti
def test_streams_message_by_message_and_seeks_back(semkitti_bags, semkitti_frames):
    seq = dtsbench.open_dataset(semkitti_bags["mcap"]).sequence("00")
    assert seq._reader is None  # opening reads the summary only
    seq.frame(0)
    it = seq._it
    seq.frame(1)
    assert seq._it is it  # the next message comes from the same open iterator
    f3 = seq.frame(3)  # a jump ahead skips message 2 without decoding it
    assert same_bits(f3.scan.points, semkitti_frames[3].scan.points)
    assert seq._reader is None  # closed after the last message
    f0 = seq.frame(0)  # back to the start: reopened
    assert same_bits(f0.scan.points, semkitti_frames[0].scan.points) and f0.scan.timestamp == 0.0


# --- PointCloud2 decoding ----------------------------------------------------------------------

_NP = {k: np.dtype(v) for k, v in POINTFIELD_TYPES.items()}


@st.composite
def cloud_layouts(draw):
    """Random PointCloud2 layouts: datatypes, field order, gaps, point_step, row padding, byte order."""
    inten = draw(st.sampled_from(["intensity", "reflectivity", None]))
    names = ["x", "y", "z"] + ([inten] if inten else []) + draw(st.sampled_from([[], ["ring"], ["t", "ring"]]))
    order = draw(st.permutations(names))
    types = {n: draw(st.sampled_from(sorted(_NP))) if n not in ("x", "y", "z") else draw(st.sampled_from([7, 8, 3, 5]))
             for n in names}
    fields, off = [], 0
    for n in order:
        off += draw(st.integers(0, 3))  # unaligned gaps between fields
        fields.append(Field(n, off, types[n], 1))
        off += _NP[types[n]].itemsize
    point_step = off + draw(st.integers(0, 5))
    height = draw(st.integers(1, 3))
    width = draw(st.integers(0, 12))
    row_pad = draw(st.integers(0, 7)) if height > 1 else 0
    big = draw(st.booleans())
    seed = draw(st.integers(0, 2**31 - 1))
    return fields, point_step, height, width, row_pad, big, seed


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cloud_layouts())
def test_decoder_any_layout_datatype_and_point_step(layout):
    fields, point_step, height, width, row_pad, big, seed = layout
    rng = np.random.default_rng(seed)
    order = ">" if big else "<"
    dt = np.dtype({"names": [f.name for f in fields], "formats": [order + _NP[f.datatype].str[1:] for f in fields],
                   "offsets": [f.offset for f in fields], "itemsize": point_step})
    n = height * width
    rec = np.zeros(n, dt)
    values = {}
    for f in fields:
        kind = _NP[f.datatype]
        if kind.kind == "f":
            v = rng.normal(0, 30, n).astype(kind)
            v[rng.random(n) < 0.2] = np.nan  # organised clouds' padding
            if f.name not in ("x", "y", "z"):
                v[rng.random(n) < 0.1] = np.inf
        else:
            info = np.iinfo(kind)
            v = rng.integers(info.min, info.max, n, endpoint=True, dtype=np.int64).astype(kind)
        rec[f.name] = v
        values[f.name] = v
    row_bytes = width * point_step
    row_step = row_bytes + row_pad
    data = bytearray(rng.integers(0, 256, height * row_step, dtype=np.uint8).tobytes())  # garbage in the gaps
    flat = rec.tobytes()
    for r in range(height):
        data[r * row_step:r * row_step + row_bytes] = flat[r * row_bytes:(r + 1) * row_bytes]
    # the gaps inside a point hold garbage too: decode must read the named fields only
    got, kept = decode_pointcloud2(fields, bytes(data), height=height, width=width, point_step=point_step,
                                   row_step=row_step, is_bigendian=big)
    x, y, z = (values[k].astype(np.float32) for k in "xyz")
    keep = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
    inten_name = next((k for k in ("intensity", "reflectivity") if k in values), None)
    inten = values[inten_name].astype(np.float32) if inten_name else np.zeros(n, np.float32)
    inten = np.where(np.isfinite(inten), inten, np.float32(0))
    want = np.column_stack([x, y, z, inten]).astype(np.float32)[keep]
    assert got.dtype == np.float32 and got.shape == (int(keep.sum()), 4)
    assert same_bits(got, want)
    assert (kept is None) == keep.all() and (kept is None or np.array_equal(kept, keep))


def test_decoder_refuses_clouds_it_cannot_read():
    xyz = [Field("x", 0, 7), Field("y", 4, 7), Field("z", 8, 7)]
    ok = dict(height=1, width=2, point_step=12, row_step=24)
    with pytest.raises(ValueError, match="no field z"):
        decode_pointcloud2(xyz[:2], bytes(24), **ok)
    with pytest.raises(ValueError, match="need 24"):
        decode_pointcloud2(xyz, bytes(20), **ok)
    with pytest.raises(ValueError, match="datatype 9"):
        decode_pointcloud2([*xyz[:2], Field("z", 8, 9)], bytes(24), **ok)
    with pytest.raises(ValueError, match="overruns"):
        decode_pointcloud2([*xyz[:2], Field("z", 8, 8)], bytes(24), **ok)
    with pytest.raises(ValueError, match="row_step"):
        decode_pointcloud2(xyz, bytes(48), height=2, width=2, point_step=12, row_step=20)
    assert decode_pointcloud2(xyz, b"", height=0, width=0, point_step=12, row_step=0)[0].shape == (0, 4)


# --- tf ----------------------------------------------------------------------------------------


def _T(yaw: float, t) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = t
    return T


def _add(buf: TfBuffer, parent, child, stamp, T, static=False):
    buf.add(parent, child, stamp, T[:3, 3], matrix_to_quat(T[:3, :3]), static)


def test_tf_chain_interpolation_and_branches():
    buf = TfBuffer()
    A, B0, B1, C, G = _T(0.3, [5, 1, 0]), _T(0.0, [0, 0, 0]), _T(0.2, [2, 0, 0]), _T(0.01, [1.2, 0, 1.7]), _T(-1, [3, 3, 0])
    _add(buf, "map", "odom", 0, A, static=True)
    _add(buf, "odom", "base_link", 100, B0)
    _add(buf, "/odom", "base_link", 200, B1)  # ROS 1's leading slash is the same frame
    _add(buf, "base_link", "velodyne", 0, C, static=True)
    _add(buf, "map", "gps", 0, G, static=True)
    buf.finish()
    assert buf.chain("velodyne") == ["velodyne", "base_link", "odom", "map"]
    np.testing.assert_allclose(buf.lookup("map", "velodyne", 200), A @ B1 @ C, atol=1e-12)
    np.testing.assert_allclose(buf.lookup("odom", "velodyne", 100), B0 @ C, atol=1e-12)
    np.testing.assert_allclose(buf.lookup("map", "velodyne", 150), A @ _T(0.1, [1, 0, 0]) @ C, atol=1e-12)
    np.testing.assert_allclose(buf.lookup("map", "velodyne", 999), A @ B1 @ C, atol=1e-12)  # held after the last
    np.testing.assert_allclose(buf.lookup("gps", "velodyne", 200), np.linalg.inv(G) @ A @ B1 @ C, atol=1e-12)
    assert buf.lookup("map", "camera", 0) is None


def test_quaternion_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        R = quat_to_matrix(q)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(R)), R, atol=1e-12)


# --- bad input: one line, exit 2 ---------------------------------------------------------------


def write_messages(path: Path, messages, storage: str = "mcap") -> Path:
    """A bag of arbitrary messages: [(topic, msgtype, stamp ns, build(types) -> msg)]."""
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    ros1 = storage == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in ts.types:
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    if ros1:
        from rosbags.rosbag1 import Writer

        w, ser = Writer(path), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        w, ser = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP), ts.serialize_cdr
    conns = {}
    with w:
        for topic, msgtype, stamp, build in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
            w.write(conns[topic], stamp, ser(build(ts.types, ros1), msgtype))
    return path


def _header(T, ros1, stamp, frame):
    time = T["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9)
    if ros1:
        return T["std_msgs/msg/Header"](seq=0, stamp=time, frame_id=frame)
    return T["std_msgs/msg/Header"](stamp=time, frame_id=frame)


def cloud(points: np.ndarray, names=("x", "y", "z", "intensity"), frame="velodyne", stamp=10**9):
    pts = np.ascontiguousarray(points, np.float32)

    def build(T, ros1):
        fields = [T["sensor_msgs/msg/PointField"](name=n, offset=4 * k, datatype=7, count=1) for k, n in enumerate(names)]
        return T["sensor_msgs/msg/PointCloud2"](
            header=_header(T, ros1, stamp, frame), height=1, width=len(pts), fields=fields, is_bigendian=False,
            point_step=4 * pts.shape[1], row_step=4 * pts.shape[1] * len(pts), data=pts.view(np.uint8).reshape(-1),
            is_dense=True)
    return build


def tf_msg(parent, child, t, q, stamp=10**9):
    def build(T, ros1):
        V, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
        return T["tf2_msgs/msg/TFMessage"](transforms=[T["geometry_msgs/msg/TransformStamped"](
            header=_header(T, ros1, stamp, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](translation=V(x=t[0], y=t[1], z=t[2]),
                                                       rotation=Q(x=q[0], y=q[1], z=q[2], w=q[3])))])
    return build


PC2, TF = "sensor_msgs/msg/PointCloud2", "tf2_msgs/msg/TFMessage"
PTS = np.array([[1, 2, 3, 0.5], [4, 5, 6, 0.25]], np.float32)


def one_line_error(capsys, argv, *expected):
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert len(err) == 1 and err[0].startswith("dtsbench: error: "), err
    for e in expected:
        assert e in err[0], err[0]
    return err[0]


def evaluate_args(data, out, *more):
    return ["evaluate", "--data", str(data), "--segmenter", "projection", "--fuser", "none", "--out", str(out),
            "--no-progress", "--json", *more]


@needs_semkitti
@pytest.mark.parametrize("storage", ("mcap", "ros1", "sqlite3"))
def test_truncated_bag_is_one_line(semkitti_bags, tmp_path, capsys, storage):
    src = semkitti_bags[storage]
    if src.is_dir():
        dst = tmp_path / "cut"
        shutil.copytree(src, dst)
        store = next(p for p in dst.iterdir() if p.suffix in (".mcap", ".db3"))
    else:
        dst = store = tmp_path / "cut.bag"
        shutil.copy(src, dst)
    data = store.read_bytes()
    store.write_bytes(data[: len(data) * 2 // 3])
    one_line_error(capsys, evaluate_args(dst, tmp_path / "o"), str(dst), "truncated")


def test_topic_of_another_type_and_topic_choice(tmp_path, capsys):
    bag = write_messages(tmp_path / "two", [("/front", PC2, 10**9, cloud(PTS)), ("/rear", PC2, 10**9, cloud(PTS[:1])),
                                            ("/tf", TF, 10**9, tf_msg("odom", "velodyne", [0, 0, 0], [0, 0, 0, 1]))])
    one_line_error(capsys, evaluate_args(bag, tmp_path / "o1"), "2 PointCloud2 topics (/front, /rear)", "--topic")
    one_line_error(capsys, evaluate_args(bag, tmp_path / "o2", "--topic", "/tf"),
                   "topic /tf is a tf2_msgs/msg/TFMessage, not a sensor_msgs/msg/PointCloud2")
    one_line_error(capsys, evaluate_args(bag, tmp_path / "o3", "--topic", "/nope"), "no topic '/nope'", "/front, /rear")
    one_line_error(capsys, evaluate_args(bag, tmp_path / "o4", "--topic", "/rear", "--fixed-frame", "world"),
                   "--fixed-frame 'world' is not in /tf")
    f = dtsbench.open_dataset(bag, options={"topic": "/rear"}).sequence("two").frame(0)
    assert same_bits(f.scan.points, PTS[:1])


def test_cloud_without_z_is_one_line(tmp_path, capsys):
    bag = write_messages(tmp_path / "noz", [("/points", PC2, 10**9, cloud(PTS[:, :2], names=("x", "y")))])
    one_line_error(capsys, evaluate_args(bag, tmp_path / "o"), "topic /points message 0", "no field z")


@pytest.mark.parametrize("storage", ("mcap", "ros1"))
def test_non_finite_transform_is_one_line(tmp_path, capsys, storage):
    bag = write_messages(bag_path(tmp_path, "nan", storage), [
        ("/tf", TF, 10**9, tf_msg("odom", "velodyne", [0, float("nan"), 0], [0, 0, 0, 1])),
        ("/points", PC2, 10**9, cloud(PTS))], storage)
    one_line_error(capsys, evaluate_args(bag, tmp_path / "o"), "/tf message 0", "odom -> velodyne is not finite")


def test_empty_and_not_a_bag(tmp_path, capsys):
    bad = tmp_path / "junk.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + bytes(100))
    one_line_error(capsys, evaluate_args(bad, tmp_path / "o"), str(bad))
    bag = write_messages(tmp_path / "tfonly", [("/tf", TF, 10**9, tf_msg("odom", "velodyne", [0, 0, 0], [0, 0, 0, 1]))])
    one_line_error(capsys, evaluate_args(bag, tmp_path / "o2"), "no sensor_msgs/PointCloud2 topic", "/tf (tf2_msgs/msg/TFMessage)")


@needs_semkitti
@pytest.mark.parametrize("storage", ("mcap", "ros1"))
def test_corrupted_bytes_give_a_data_error_or_scans(semkitti_frames, tmp_path, storage):
    """Random bytes of a bag overwritten: the reader reads it or raises DataError (the CLI's one line)."""
    from dtsbench.errors import DataError

    scans = [dtsbench.Scan(f.scan.points[::400], f.scan.pose, f.scan.timestamp, "00", i)
             for i, f in enumerate(semkitti_frames[:3])]
    src = write_bag(bag_path(tmp_path, "small", storage), scans, storage=storage)
    store = src if storage == "ros1" else next(src.glob("*.mcap"))
    data = store.read_bytes()
    rng = np.random.default_rng(7)
    outcomes = set()
    for trial in range(25):
        d = bytearray(data)
        for pos in rng.integers(0, len(d), rng.integers(1, 6)):
            d[pos] = rng.integers(0, 256)
        p = tmp_path / f"bad{trial}{store.suffix}"
        p.write_bytes(bytes(d))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ds = dtsbench.open_dataset(p)
                for seq_id in ds.sequences:
                    list(ds.sequence(seq_id).frames())
            outcomes.add("read")
        except DataError as exc:
            assert "\n" not in str(exc) and str(exc).startswith(str(p)), str(exc)
            outcomes.add("error")
    assert outcomes == {"read", "error"}  # both happen: flipped point bytes still read, a broken record does not


def test_missing_rosbags_names_the_group(tmp_path, capsys, monkeypatch):
    bag = write_messages(tmp_path / "b", [("/points", PC2, 10**9, cloud(PTS))])
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)
    one_line_error(capsys, evaluate_args(bag, tmp_path / "o"), "optional dependency group 'ros'")


def test_organised_cloud_with_nan_padding_and_float64_reflectivity(tmp_path):
    # an Ouster-like organised cloud: 2 x 3, float64 x/y/z, uint16 reflectivity, padding, NaN holes
    dt = np.dtype({"names": ["x", "y", "z", "reflectivity"], "formats": ["<f8", "<f8", "<f8", "<u2"],
                   "offsets": [0, 8, 16, 26], "itemsize": 32})
    rec = np.zeros(6, dt)
    rng = np.random.default_rng(1)
    for k in "xyz":
        rec[k] = rng.normal(0, 10, 6)
    rec["reflectivity"] = np.arange(6) * 1000
    rec["x"][[1, 4]] = np.nan

    def build(T, ros1):
        F = T["sensor_msgs/msg/PointField"]
        fields = [F(name="x", offset=0, datatype=8, count=1), F(name="y", offset=8, datatype=8, count=1),
                  F(name="z", offset=16, datatype=8, count=1), F(name="reflectivity", offset=26, datatype=4, count=1)]
        return T["sensor_msgs/msg/PointCloud2"](
            header=_header(T, ros1, 5 * 10**9, "os_sensor"), height=2, width=3, fields=fields, is_bigendian=False,
            point_step=32, row_step=96, data=np.frombuffer(rec.tobytes(), np.uint8).copy(), is_dense=False)

    for storage in ("mcap", "ros1"):
        bag = write_messages(bag_path(tmp_path, f"ouster_{storage}", storage), [("/ouster/points", PC2, 5 * 10**9, build)],
                             storage)
        f = dtsbench.open_dataset(bag).sequence(f"ouster_{storage}").frame(0)
        keep = np.isfinite(rec["x"])
        want = np.column_stack([rec["x"], rec["y"], rec["z"], rec["reflectivity"]]).astype(np.float32)[keep]
        assert same_bits(f.scan.points, want)
        assert np.array_equal(f.scan.pose, np.eye(4))
        assert np.array_equal(f.kept, keep)  # over the message's 2 x 3 points, row-major
    # a prediction file holds one label per point of the message, a dropped one 0xFFFF
    out = tmp_path / "pred"
    assert main(["evaluate", "--data", str(bag), "--segmenter", "projection", "--fuser", "none",
                 "--out", str(tmp_path / "o"), "--save-predictions", str(out), "--no-progress", "--json"]) == 0
    labels = np.fromfile(out / "ouster_ros1" / "000000.label", "<u4")
    assert len(labels) == 6 and (labels[~keep] == 0xFFFF).all() and (labels[keep] < 4).all()


# --- evaluate on a bag == evaluate on the folder -----------------------------------------------


def _labels(folder: Path) -> list[np.ndarray]:
    return [np.fromfile(p, np.uint32) for p in sorted(folder.glob("*.label"))]


@needs_semkitti
@pytest.mark.slow
def test_evaluate_semantic_kitti_bag_gives_the_folders_labels(semkitti_bags, tmp_path, capsys):
    common = ["--segmenter", "projection", "--fuser", "none,bayes", "--max-frames", str(N_SEMKITTI),
              "--no-progress", "--json"]
    assert main(["evaluate", "--data", str(SEMKITTI), "--out", str(tmp_path / "of"),
                 "--save-predictions", str(tmp_path / "pf"), *common]) == 0
    assert main(["evaluate", "--data", str(semkitti_bags["mcap"]), "--out", str(tmp_path / "ob"),
                 "--save-predictions", str(tmp_path / "pb"), "--topic", "/points", "--fixed-frame", "map",
                 *common]) == 0
    capsys.readouterr()
    from dtsbench.outputs.predictions import PredictionWriter

    to_semantic_kitti = PredictionWriter(dtsbench.open_dataset(SEMKITTI), tmp_path).inverse  # the folder's ids
    for fuser in ("none", "bayes"):
        folder = _labels(tmp_path / "pf" / fuser / "sequences" / "00" / "predictions")
        bag = _labels(tmp_path / "pb" / fuser / "00")  # one file per message: 000000.label, ...
        assert len(folder) == len(bag) == N_SEMKITTI
        for a, b in zip(folder, bag):
            assert np.array_equal(a, to_semantic_kitti[b])  # the SemanticKITTI writer's ids


@needs_raw
@pytest.mark.slow
def test_evaluate_raw_kitti_ros1_bag_gives_the_folders_labels(raw_bags, tmp_path, capsys):
    common = ["--segmenter", "projection", "--fuser", "none,bayes", "--no-progress", "--json"]
    raw_root = RAW.parent.parent
    assert main(["evaluate", "--data", str(raw_root), "--out", str(tmp_path / "of"),
                 "--save-predictions", str(tmp_path / "pf"), *common]) == 0
    assert main(["evaluate", "--data", str(raw_bags["ros1"]), "--out", str(tmp_path / "ob"),
                 "--save-predictions", str(tmp_path / "pb"), *common]) == 0
    capsys.readouterr()
    for fuser in ("none", "bayes"):  # no poses on either side: bayes estimates the motion by ICP
        folder = _labels(tmp_path / "pf" / fuser / raw_root.name)
        bag = _labels(tmp_path / "pb" / fuser / "raw")
        assert len(folder) == len(bag) == 5
        assert all(np.array_equal(a, b) for a, b in zip(folder, bag))
