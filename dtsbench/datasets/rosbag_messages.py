"""The messages a ROS bag reader decodes: sensor_msgs/PointCloud2 as (N, 4) float32, the tf tree as poses.

``decode_pointcloud2`` reads any PointField datatype, offset, point step and byte order through one
numpy structured dtype (no loop over points). ``TfBuffer`` composes the chain of ``/tf`` and
``/tf_static`` transforms from a frame to another at a stamp, each dynamic one interpolated (linear
translation, slerp rotation) and held at its first / last sample outside them. Needs no ``rosbags``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np

INTENSITY_FIELDS = ("intensity", "reflectivity")

# sensor_msgs/PointField datatypes -> numpy type codes (no byte order)
POINTFIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


@dataclass(frozen=True)
class Field:
    """One sensor_msgs/PointField (name, byte offset in a point, datatype 1..8, count)."""

    name: str
    offset: int
    datatype: int
    count: int = 1


def cloud_dtype(fields: Iterable[Any], point_step: int, bigendian: bool = False) -> np.dtype:
    """A structured dtype of ``itemsize`` point_step holding the first x, y, z and intensity fields
    (others are skipped); ValueError for one of an unknown datatype or that overruns the point."""
    wanted = {"x", "y", "z", *INTENSITY_FIELDS}
    order = ">" if bigendian else "<"
    out_names, formats, offsets = [], [], []
    for f in fields:
        name = str(f.name)
        if name not in wanted or name in out_names:
            continue
        code = POINTFIELD_TYPES.get(int(f.datatype))
        if code is None:
            raise ValueError(f"field {name!r} has datatype {int(f.datatype)}, not one of PointField's 1..8")
        size = np.dtype(code).itemsize
        off = int(f.offset)
        if off < 0 or off + size > point_step:
            raise ValueError(f"field {name!r} ({size} bytes at offset {off}) overruns the point_step of {point_step}")
        out_names.append(name)
        formats.append(order + code)
        offsets.append(off)
    return np.dtype({"names": out_names, "formats": formats, "offsets": offsets, "itemsize": int(point_step)})


def decode_pointcloud2(fields: Iterable[Any], data: Any, *, height: int, width: int, point_step: int,
                       row_step: int, is_bigendian: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """(points, kept): a PointCloud2's (N, 4) float32 x, y, z, intensity (else reflectivity, else 0)
    without the points whose x, y or z is not finite, and the (height * width,) row-major mask of
    those kept or None when all were. ``data``: bytes or a uint8 array. Raises ValueError saying
    what is wrong (no x, y or z; a bad point_step or row_step; data shorter than the header says).
    """
    fields = list(fields)
    height, width, point_step, row_step = int(height), int(width), int(point_step), int(row_step)
    have = [str(f.name) for f in fields]
    missing = [n for n in ("x", "y", "z") if n not in have]
    if missing:
        raise ValueError(f"the cloud has no field {', '.join(missing)} (its fields: {', '.join(have) or 'none'})")
    if height < 0 or width < 0:
        raise ValueError(f"height {height} and width {width} must not be negative")
    n = height * width
    if n == 0:
        return np.zeros((0, 4), np.float32), None
    if point_step <= 0:
        raise ValueError(f"point_step {point_step} must be positive")
    if row_step < width * point_step and height > 1:
        raise ValueError(f"row_step {row_step} is less than width {width} * point_step {point_step}")
    buf = np.frombuffer(memoryview(data), dtype=np.uint8) if not isinstance(data, np.ndarray) \
        else np.ascontiguousarray(data, dtype=np.uint8).reshape(-1)
    need = (height - 1) * max(row_step, width * point_step) + width * point_step
    if buf.size < need:
        raise ValueError(f"the cloud's data has {buf.size} bytes; {height} x {width} points of {point_step} "
                         f"bytes (row_step {row_step}) need {need}")
    dt = cloud_dtype(fields, point_step, bool(is_bigendian))
    stride = row_step if height > 1 else width * point_step
    rec = np.ndarray((height, width), dtype=dt, buffer=buf, offset=0, strides=(stride, point_step)).reshape(-1)
    pts = np.empty((n, 4), np.float32)
    for k, name in enumerate(("x", "y", "z")):
        pts[:, k] = rec[name]
    inten = next((name for name in INTENSITY_FIELDS if name in dt.names), None)
    pts[:, 3] = 0.0 if inten is None else rec[inten]
    pts[~np.isfinite(pts[:, 3]), 3] = 0.0
    keep = np.isfinite(pts[:, :3]).all(axis=1)
    return (pts, None) if keep.all() else (pts[keep], keep)


def encode_pointcloud2(points: np.ndarray) -> dict[str, Any]:
    """The PointCloud2 fields of (N, 4) float32 points: x, y, z, intensity float32, 16 bytes a point."""
    pts = np.ascontiguousarray(points, dtype="<f4").reshape(-1, 4)
    fields = [Field(n, 4 * k, 7, 1) for k, n in enumerate(("x", "y", "z", "intensity"))]
    return dict(height=1, width=len(pts), fields=fields, is_bigendian=False, point_step=16,
                row_step=16 * len(pts), data=pts.view(np.uint8).reshape(-1), is_dense=True)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(x, y, z, w) quaternion -> 3x3 rotation (normalised first)."""
    x, y, z, w = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """3x3 rotation -> (x, y, z, w) (through scipy: the nearest rotation of a near-orthonormal R)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(R, np.float64)).as_quat()


def _slerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    q0 = q0 / np.linalg.norm(q0)
    q1 = q1 / np.linalg.norm(q1)
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + a * (q1 - q0)
        return q / np.linalg.norm(q)
    th = np.arccos(min(d, 1.0))
    return (np.sin((1 - a) * th) * q0 + np.sin(a * th) * q1) / np.sin(th)


def strip_frame(frame: str) -> str:
    return str(frame).lstrip("/")


@dataclass
class _Edge:
    parent: str
    static: bool
    stamps: list = field(default_factory=list)
    t: list = field(default_factory=list)
    q: list = field(default_factory=list)

    def finish(self) -> None:
        order = np.argsort(np.asarray(self.stamps, np.int64), kind="stable")
        self.stamps = np.asarray(self.stamps, np.int64)[order]
        self.t = np.asarray(self.t, np.float64).reshape(-1, 3)[order]
        self.q = np.asarray(self.q, np.float64).reshape(-1, 4)[order]

    def at(self, stamp: int) -> np.ndarray:
        """parent <- child at ``stamp`` (4x4)."""
        k = len(self.stamps)
        j = int(np.searchsorted(self.stamps, stamp))
        if self.static or j in (0, k) or self.stamps[j] == stamp:   # a sample, or held at an end
            i = k - 1 if self.static or j == k else j
            t, q = self.t[i], self.q[i]
        else:
            s0, s1 = self.stamps[j - 1], self.stamps[j]
            a = float(stamp - s0) / float(s1 - s0)
            t = self.t[j - 1] + a * (self.t[j] - self.t[j - 1])
            q = _slerp(self.q[j - 1], self.q[j], a)
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(q)
        T[:3, 3] = t
        return T


class TfBuffer:
    """The /tf and /tf_static transforms of a bag: a tree of child -> parent edges over time."""

    def __init__(self) -> None:
        self.edges: dict[str, _Edge] = {}

    def add(self, parent: str, child: str, stamp: int, t, q, static: bool) -> None:
        parent, child = strip_frame(parent), strip_frame(child)
        e = self.edges.get(child)
        if e is None or (static and not e.static):
            e = self.edges[child] = _Edge(parent, static)
        elif e.static and not static:
            return  # a static edge wins over dynamic samples of the same child
        if e.static:  # the latest static transform of a child holds
            e.stamps, e.t, e.q = [int(stamp)], [t], [q]
            e.parent = parent
            return
        e.stamps.append(int(stamp))
        e.t.append(t)
        e.q.append(q)

    def finish(self) -> "TfBuffer":
        for e in self.edges.values():
            e.finish()
        return self

    def __bool__(self) -> bool:
        return bool(self.edges)

    def knows(self, frame: str) -> bool:
        frame = strip_frame(frame)
        return frame in self.edges or any(e.parent == frame for e in self.edges.values())

    def chain(self, frame: str) -> list[str]:
        """``frame``, its parent, ..., the root of its tree."""
        out = [strip_frame(frame)]
        while out[-1] in self.edges:
            p = self.edges[out[-1]].parent
            if p in out:  # a loop: stop (tf forbids them; do not hang on a bad bag)
                break
            out.append(p)
        return out

    def _up(self, path: list[str], stamp: int) -> np.ndarray:
        T = np.eye(4)
        for child in reversed(path[:-1]):
            T = T @ self.edges[child].at(stamp)
        return T

    def lookup(self, target: str, source: str, stamp: int) -> np.ndarray | None:
        """target <- source at ``stamp`` (4x4), or None where the two frames are not connected."""
        ps, pt = self.chain(source), self.chain(target)
        common = next((f for f in ps if f in pt), None)
        if common is None:
            return None
        T_src = self._up(ps[:ps.index(common) + 1], stamp)
        if common == pt[0]:
            return T_src
        return np.linalg.inv(self._up(pt[:pt.index(common) + 1], stamp)) @ T_src
