"""ROS bags as data sets (predict-only): ROS 2 (MCAP or sqlite3) and ROS 1 ``.bag``, through ``rosbags``.

A bag file, a ROS 2 bag folder (``metadata.yaml``) or a folder of bags (one sequence each, named
after the file without its suffix or the folder). One ``sensor_msgs/PointCloud2`` topic is read
message by message (``topic``, else the bag's only one); each message is a scan, its timestamp the
header stamp (else the log time) since the first message, its pose the cloud's frame in the fixed
frame (``fixed_frame``, else the root of its tf tree) from ``/tf`` and ``/tf_static``, identity
without transforms. docs/robots.md has the rules in full. ``write_bag`` goes the other way.
"""
from __future__ import annotations

import contextlib
import os
import warnings
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from dtsbench.datasets.base import Dataset, Frame, Sequence
from dtsbench.datasets.io import finite_points, within
from dtsbench.datasets.rosbag_messages import TfBuffer, decode_pointcloud2, encode_pointcloud2, matrix_to_quat, strip_frame
from dtsbench.errors import DataError, DtsbenchError
from dtsbench.labels import OBJECTS, ClassSet, get_class_set
from dtsbench.scan import Scan

BAG_SUFFIXES = (".mcap", ".db3", ".bag")
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
TFMESSAGE = "tf2_msgs/msg/TFMessage"
TF_TOPICS = ("/tf", "/tf_static")


def _rosbags():
    try:
        from rosbags.highlevel import AnyReader
    except ImportError:
        raise DtsbenchError("reading ROS bags needs the optional dependency group 'ros': "
                            "pip install 'dtsbench[ros]' (the rosbags package)") from None
    return AnyReader


def is_bag(path: Path) -> bool:
    """A bag file by suffix, or a ROS 2 bag folder (metadata.yaml)."""
    return (path / "metadata.yaml").is_file() if path.is_dir() else path.suffix in BAG_SUFFIXES and path.is_file()


def _stamp_ns(header: Any) -> int:
    st = header.stamp
    return int(st.sec) * 1_000_000_000 + int(getattr(st, "nanosec", getattr(st, "nsec", 0)))


def _read_error(path: Path, exc: BaseException, what: str = "cannot read the bag") -> DataError:
    text = " ".join(str(a) for a in exc.args) or type(exc).__name__
    text = " ".join("".join(c if c.isprintable() else " " for c in text).split())  # one line, whatever it held
    if len(text) > 240:
        text = text[:240] + " ..."
    return DataError(path, f"{what} (truncated or not a ROS bag?): {text}")


class RosbagSequence(Sequence):
    """One PointCloud2 topic of one bag, read message by message."""

    has_labels = False

    def __init__(self, seq_id: str, path: Path, topic: str | None = None, fixed_frame: str | None = None):
        self.id = seq_id
        self.path = Path(path)
        self.fixed_frame = strip_frame(fixed_frame) if fixed_frame else None
        AnyReader = _rosbags()
        try:
            with AnyReader([self.path]) as reader:
                topics = {name: (info.msgtype, info.msgcount) for name, info in reader.topics.items()}
                self._tf_topics = [t for t in TF_TOPICS if topics.get(t, (None,))[0] == TFMESSAGE]
        except Exception as exc:  # rosbags' reader, storage and type-system errors
            raise _read_error(self.path, exc) from None
        clouds = sorted(t for t, (mt, _) in topics.items() if mt == POINTCLOUD2)
        if topic is None:
            if not clouds:
                listed = ", ".join(f"{t} ({mt})" for t, (mt, _) in sorted(topics.items())) or "none"
                raise DataError(self.path, f"no sensor_msgs/PointCloud2 topic; its topics: {listed}")
            if len(clouds) > 1:
                raise DataError(self.path, f"{len(clouds)} PointCloud2 topics ({', '.join(clouds)}); "
                                           "pick one with --topic")
            topic = clouds[0]
        if topic not in topics:
            raise DataError(self.path, f"no topic {topic!r}; its PointCloud2 topics: {', '.join(clouds) or 'none'}")
        if topics[topic][0] != POINTCLOUD2:
            raise DataError(self.path, f"topic {topic} is a {topics[topic][0]}, not a sensor_msgs/msg/PointCloud2")
        self.topic = topic
        self.count = int(topics[topic][1])
        self._tf: TfBuffer | None = None
        self._reader, self._it, self._next = None, None, 0
        self._t0: int | None = None
        self._warned = False

    def __len__(self) -> int:
        return self.count

    def tf(self) -> TfBuffer:
        """The bag's transforms, read on the first call (before any cloud: one generator at a time)."""
        if self._tf is not None:
            return self._tf
        buf = TfBuffer()
        if self._tf_topics:
            reader = self._open_reader()  # stays open for the clouds
            seen = {t: 0 for t in self._tf_topics}   # messages of each topic so far
            topic = self._tf_topics[0]
            try:
                conns = [c for c in reader.connections if c.topic in self._tf_topics]
                for conn, logtime, raw in reader.messages(connections=conns):
                    topic = conn.topic
                    k = seen[topic]
                    seen[topic] = k + 1
                    for ts in reader.deserialize(raw, conn.msgtype).transforms:
                        tr, rot = ts.transform.translation, ts.transform.rotation
                        t = np.array([tr.x, tr.y, tr.z], np.float64)
                        q = np.array([rot.x, rot.y, rot.z, rot.w], np.float64)
                        parent, child = strip_frame(ts.header.frame_id), strip_frame(ts.child_frame_id)
                        if not (np.isfinite(t).all() and np.isfinite(q).all()) or np.linalg.norm(q) < 1e-6:
                            raise DataError(self.path, f"{conn.topic} message {k}: the transform {parent} -> "
                                                       f"{child} is not finite (or its rotation is zero)")
                        buf.add(parent, child, _stamp_ns(ts.header) or logtime, t, q, topic == "/tf_static")
            except DtsbenchError:
                self.close()
                raise
            except Exception as exc:
                self.close()
                raise _read_error(self.path, exc, f"cannot read {topic} message {seen[topic]}") from None
        self._tf = buf.finish()
        return self._tf

    def pose(self, frame_id: str, stamp: int) -> np.ndarray:
        tf = self.tf()
        frame_id = strip_frame(frame_id)
        if self.fixed_frame is not None and not tf.knows(self.fixed_frame):
            frames = set(tf.edges) | {e.parent for e in tf.edges.values()}
            raise DataError(self.path, f"--fixed-frame {self.fixed_frame!r} is not in /tf or /tf_static"
                                       + (f" (its frames: {', '.join(sorted(frames))})" if tf else
                                          " (the bag has no transforms)"))
        if not tf.knows(frame_id):
            if self.fixed_frame is not None:
                raise DataError(self.path, f"no transform from the cloud's frame {frame_id!r} to --fixed-frame "
                                           f"{self.fixed_frame!r}")
            if tf and not self._warned:
                warnings.warn(f"{self.path}: no transform for the cloud's frame {frame_id!r} in /tf: every pose "
                              "is the identity", stacklevel=3)
                self._warned = True
            return np.eye(4)
        target = self.fixed_frame or tf.chain(frame_id)[-1]
        T = tf.lookup(target, frame_id, stamp)
        if T is None:
            raise DataError(self.path, f"the cloud's frame {frame_id!r} is not connected to {target!r} in /tf")
        if not np.isfinite(T).all():
            raise DataError(self.path, f"the transform {target} <- {frame_id} at {stamp} ns is not finite")
        return T

    def close(self) -> None:
        if getattr(self, "_reader", None) is not None:
            with contextlib.suppress(Exception):
                self._reader.close()
        self._reader, self._it, self._next = None, None, 0

    def __del__(self) -> None:
        self.close()

    def _open_reader(self):
        if self._reader is None:
            AnyReader = _rosbags()
            try:
                reader = AnyReader([self.path])
                reader.open()
            except Exception as exc:
                raise _read_error(self.path, exc) from None
            self._reader = reader
        return self._reader

    def _restart(self) -> None:
        """A fresh pass over the cloud messages (the open reader kept; opened where closed)."""
        reader = self._open_reader()
        if self._it is not None:
            self._it.close()
        self._it = reader.messages(connections=[c for c in reader.connections if c.topic == self.topic])
        self._next = 0

    def _raw(self, index: int):
        try:
            item = next(self._it)
        except StopIteration:
            self.close()
            raise DataError(self.path, f"topic {self.topic}: the bag ends after {index} messages, its index "
                                       f"says {self.count} (truncated?)") from None
        except Exception as exc:
            self.close()
            raise _read_error(self.path, exc, f"topic {self.topic}: cannot read message {index}") from None
        self._next = index + 1
        return item

    def _decode(self, index: int, item) -> tuple[Any, int]:
        conn, logtime, raw = item
        try:
            msg = self._reader.deserialize(raw, conn.msgtype)
        except Exception as exc:
            raise _read_error(self.path, exc, f"topic {self.topic}: cannot decode message {index}") from None
        return msg, _stamp_ns(msg.header) or int(logtime)

    def frame(self, index: int) -> Frame:
        if not 0 <= index < self.count:
            raise IndexError(index)
        self.tf()
        if self._it is None or index != self._next:
            self._restart()
        while self._next < index:  # skip without decoding (a restart or a jump ahead)
            i = self._next
            item = self._raw(i)
            if self._t0 is None and i == 0:
                self._t0 = self._decode(0, item)[1]
        msg, stamp = self._decode(index, self._raw(index))
        if self._t0 is None:   # index 0: a later one is reached through it (the loop above)
            self._t0 = stamp
        try:
            points, kept = decode_pointcloud2(msg.fields, msg.data, height=msg.height, width=msg.width,
                                              point_step=msg.point_step, row_step=msg.row_step,
                                              is_bigendian=bool(msg.is_bigendian))
        except ValueError as exc:
            raise DataError(self.path, f"topic {self.topic} message {index}: {exc}") from None
        points, near = finite_points(points, f"{self.path}: topic {self.topic} message {index}")
        kept = within(kept, near)
        pose = self.pose(msg.header.frame_id, stamp)
        if index == self.count - 1:
            self.close()
        return Frame(Scan(points=points, pose=pose, timestamp=(stamp - self._t0) * 1e-9, sequence=self.id,
                          frame=index, source=f"{self.path}:{self.topic}[{index}]"), kept=kept)


class RosbagDataset(Dataset):
    """The PointCloud2 messages of ROS bags, for prediction only."""

    format = "rosbag"
    description = "a ROS 2 bag (.mcap / .db3, or its folder with metadata.yaml) or ROS 1 .bag, or a folder of bags"
    accepts_files = True  # open_dataset hands it a bag file, not only a folder

    def __init__(self, root: "str | os.PathLike[str]", classes: str | None = None, *,
                 topic: str | None = None, fixed_frame: str | None = None):
        super().__init__(root, classes)
        self.topic = topic
        self.fixed_frame = fixed_frame
        self._classes = get_class_set(classes) if classes else OBJECTS
        _rosbags()
        if not self.root.exists():
            raise DataError(self.root, "no such file or folder")
        bags = [self.root] if is_bag(self.root) else []
        if not bags and self.root.is_dir():
            bags = sorted(p for p in self.root.iterdir() if is_bag(p))
        if not bags:
            raise DataError(self.root, f"not a ROS bag ({', '.join(BAG_SUFFIXES)} or a folder with metadata.yaml)")
        self.bags: dict[str, Path] = {}
        for p in bags:
            name = p.name if p.is_dir() else p.stem
            if name in self.bags:
                name = p.name
            self.bags[name] = p
        self._open: dict[str, RosbagSequence] = {}

    @classmethod
    def detect(cls, root: Path) -> bool:
        return is_bag(root) or root.is_dir() and any(p.suffix in BAG_SUFFIXES or (p / "metadata.yaml").is_file()
                                                     for p in root.iterdir())

    @property
    def classes(self) -> ClassSet:
        return self._classes

    @property
    def sequences(self) -> list[str]:
        return list(self.bags)

    def sequence(self, seq_id: str) -> RosbagSequence:
        if seq_id not in self.bags:
            raise DataError(self.root, f"no sequence {seq_id!r}; its bags: {', '.join(self.bags)}")
        if seq_id not in self._open:
            self._open[seq_id] = RosbagSequence(seq_id, self.bags[seq_id], self.topic, self.fixed_frame)
        return self._open[seq_id]


def write_bag(path: "str | os.PathLike[str]", scans: Iterable[Scan], *, topic: str = "/points",
              frame_id: str = "velodyne", odom_frame: str = "odom", map_frame: str = "map",
              tf: bool = True, storage: str = "mcap", t0_ns: int = 1_317_000_000 * 1_000_000_000) -> Path:
    """Write ``scans`` as a bag: one PointCloud2 (x, y, z, intensity float32) per scan on ``topic``.

    storage "mcap" or "sqlite3" (ROS 2, ``path`` the bag folder) or "ros1" (``path`` a .bag file).
    Stamps: ``t0_ns`` + each scan's timestamp. With ``tf``: ``/tf`` ``odom_frame -> frame_id`` at
    each scan's stamp (its pose) and ``/tf_static`` ``map_frame -> odom_frame`` (the identity).
    """
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    path = Path(path)
    ros1 = storage == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if TFMESSAGE not in ts.types:  # ROS 1's store lacks tf2_msgs: its one-line definition
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TFMESSAGE))
    T = ts.types
    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
        serialize = ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
        writer = Writer(path, version=9, storage_plugin=plugin)
        serialize = ts.serialize_cdr

    def header(stamp: int, frame: str, seq: int = 0):
        time = T["builtin_interfaces/msg/Time"](sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000)
        return T["std_msgs/msg/Header"](stamp=time, frame_id=frame, **({"seq": seq} if ros1 else {}))  # ROS 1: seq

    def transform(parent: str, child: str, stamp: int, pose: np.ndarray):
        q = matrix_to_quat(pose[:3, :3])
        return T["geometry_msgs/msg/TransformStamped"](
            header=header(stamp, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=float(pose[0, 3]), y=float(pose[1, 3]), z=float(pose[2, 3])),
                rotation=T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))))

    PointField, PointCloud2, TFMessage = (T["sensor_msgs/msg/PointField"], T["sensor_msgs/msg/PointCloud2"],
                                          T["tf2_msgs/msg/TFMessage"])
    with writer:
        cloud_conn = writer.add_connection(topic, POINTCLOUD2, typestore=ts)
        tf_conn = static_conn = None
        if tf:
            tf_conn = writer.add_connection("/tf", TFMESSAGE, typestore=ts)
            static_conn = writer.add_connection("/tf_static", TFMESSAGE, typestore=ts)
        for i, scan in enumerate(scans):
            stamp = int(t0_ns + round(float(scan.timestamp) * 1e9))
            if tf and i == 0:
                msg = TFMessage(transforms=[transform(map_frame, odom_frame, stamp, np.eye(4))])
                writer.write(static_conn, stamp, serialize(msg, TFMESSAGE))
            if tf:
                msg = TFMessage(transforms=[transform(odom_frame, frame_id, stamp, scan.pose)])
                writer.write(tf_conn, stamp, serialize(msg, TFMESSAGE))
            enc = encode_pointcloud2(scan.points)
            fields = [PointField(name=f.name, offset=f.offset, datatype=f.datatype, count=f.count) for f in enc.pop("fields")]
            msg = PointCloud2(header=header(stamp, frame_id, i), fields=fields, **enc)
            writer.write(cloud_conn, stamp, serialize(msg, POINTCLOUD2))
    return path
