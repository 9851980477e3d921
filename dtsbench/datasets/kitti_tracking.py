"""KITTI tracking reader: scans, poses from oxts, and point labels from the 3D boxes of label_02.

The root holds ``training/`` and / or ``testing/`` (``split=`` picks one, else ``training``), or is a
split folder: ``velodyne/SSSS/FFFFFF.bin``, ``label_02/SSSS.txt``, ``calib/SSSS.txt``, ``oxts/SSSS.txt``
and, optionally, exact labels in ``point_labels/SSSS/FFFFFF.label`` (the simulator's), which replace
the boxes for their frame. The rules (docs/datasets.md): class set OBJECTS; the type map in
``dtsbench/data/kitti-tracking.yaml``; a point in several scored boxes takes the first one's class
and track id + 1 as its instance; points in an unscored box or a DontCare region, and points outside
the left camera's image, are IGNORE. A labelled split needs label_02 (or point_labels) and oxts for
every sequence; a missing oxts file in ``testing`` gives identity poses. Timestamps: frame * 0.1 s.
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from dtsbench.datasets.base import Dataset, Frame, Sequence
from dtsbench.datasets.calib import TrackingCalib, read_tracking_calib
from dtsbench.datasets.io import (LABEL_IGNORE_16, cannot_read, check_rigid, finite_points, frame_number, list_frames, read_bin,
                                  read_label, read_text, warn_ignored)
from dtsbench.datasets.oxts import read_oxts, relative_to_first, velodyne_poses
from dtsbench.errors import DataError
from dtsbench.labels import IGNORE, OBJECTS, load_yaml
from dtsbench.scan import Scan

LABEL_FIELDS = 17
SPLITS = ("training", "testing")


@lru_cache(maxsize=None)
def type_map() -> dict[str, int]:
    """KITTI object type -> OBJECTS class id, or IGNORE (from kitti-tracking.yaml)."""
    return {t: (IGNORE if c == "ignore" else OBJECTS.index(c)) for t, c in load_yaml("kitti-tracking")["types"].items()}


@dataclass(frozen=True)
class Boxes:
    """The label_02 objects of one frame (B boxes), in the rectified camera frame."""

    cls: np.ndarray        # (B,) int64 OBJECTS id or IGNORE
    track: np.ndarray      # (B,) int64 track id (-1 for DontCare)
    dontcare: np.ndarray   # (B,) bool: a DontCare line (2D region only)
    box2d: np.ndarray      # (B, 4) x1 y1 x2 y2 pixels
    dims: np.ndarray       # (B, 3) h w l metres
    loc: np.ndarray        # (B, 3) x y z bottom centre
    ry: np.ndarray         # (B,) rotation about the camera y axis

    def __len__(self) -> int:
        return int(self.cls.shape[0])


def _empty_boxes() -> Boxes:
    z = np.zeros
    return Boxes(z(0, np.int64), z(0, np.int64), z(0, bool), z((0, 4)), z((0, 3)), z((0, 3)), z(0))


def read_label_02(path: "str | Path") -> dict[int, Boxes]:
    """A label_02 file as frame number -> Boxes (checks every line's field count and type)."""
    path = Path(path)
    types = type_map()
    frames, tracks, names, nums = [], [], [], []
    for lineno, line in enumerate(read_text(path, "label file").splitlines(), start=1):
        f = line.split()
        if not f:
            continue
        if len(f) != LABEL_FIELDS:
            raise DataError(path, f"line {lineno}: {len(f)} fields, expected {LABEL_FIELDS}")
        if f[2] not in types:
            raise DataError(path, f"line {lineno}: unknown object type {f[2]!r}; known: {', '.join(types)}")
        try:
            frames.append(int(f[0]))
            tracks.append(int(f[1]))
            nums.append([float(v) for v in f[3:]])
        except ValueError:
            raise DataError(path, f"line {lineno}: not a number where one is expected") from None
        names.append(f[2])
    if not frames:
        return {}
    frame_arr = np.asarray(frames)
    track_arr = np.asarray(tracks, dtype=np.int64)
    num = np.asarray(nums, dtype=np.float64)  # truncated occluded alpha x1 y1 x2 y2 h w l x y z ry
    cls = np.asarray([types[n] for n in names], dtype=np.int64)
    dontcare = np.asarray([n == "DontCare" for n in names])
    order = np.argsort(frame_arr, kind="stable")
    uniq, starts = np.unique(frame_arr[order], return_index=True)
    return {int(fr): Boxes(cls=cls[sel], track=track_arr[sel], dontcare=dontcare[sel], box2d=num[sel, 3:7],
                           dims=num[sel, 7:10], loc=num[sel, 10:13], ry=num[sel, 13])
            for fr, sel in zip(uniq, np.split(order, starts[1:]))}


def camera_fov(xyz: np.ndarray, calib: TrackingCalib, image_size=(1242, 375)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(in_fov (N,) bool, rectified camera coordinates (M, 3) and pixels (M, 2) of the M points in it):
    in front of the camera and inside the P2 image of ``image_size``. float32, column by column (no BLAS).
    """
    V = calib.velo_to_rect.astype(np.float32)
    M = (calib.P2 @ calib.velo_to_rect).astype(np.float32)  # velodyne -> homogeneous pixels
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    depth = M[2, 0] * x + M[2, 1] * y + M[2, 2] * z + M[2, 3]
    cand = np.flatnonzero(depth > 0)  # in front of the camera; only these get the full transform
    xc, yc, zc, inv = x[cand], y[cand], z[cand], 1.0 / depth[cand]
    u = (M[0, 0] * xc + M[0, 1] * yc + M[0, 2] * zc + M[0, 3]) * inv
    v = (M[1, 0] * xc + M[1, 1] * yc + M[1, 2] * zc + M[1, 3]) * inv
    w, h = image_size
    ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    sel = cand[ok]
    xs, ys, zs = x[sel], y[sel], z[sel]
    rect = np.empty((sel.shape[0], 3), dtype=np.float32)
    for r in range(3):
        rect[:, r] = V[r, 0] * xs + V[r, 1] * ys + V[r, 2] * zs + V[r, 3]
    in_fov = np.zeros(xyz.shape[0], dtype=bool)
    in_fov[sel] = True
    return in_fov, rect, np.column_stack([u[ok], v[ok]])


def points_in_boxes(rect: np.ndarray, boxes: Boxes) -> tuple[np.ndarray, np.ndarray]:
    """(points, boxes) index arrays of the pairs with the point inside the 3D box, sorted by point then
    box (DontCare boxes hold nothing); the exact test runs on the pairs within each box's bounding circle."""
    none = (np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp))
    if rect.shape[0] == 0 or len(boxes) == 0:
        return none
    h, w, l = (boxes.dims[:, k].astype(np.float32) for k in range(3))
    valid = ~boxes.dontcare & (h > 0) & (w > 0) & (l > 0)
    if not valid.any():
        return none
    rect = rect.astype(np.float32, copy=False)
    loc = boxes.loc.astype(np.float32)
    radius = 0.5 * np.sqrt(l * l + w * w)
    dx = rect[:, 0:1] - loc[:, 0]                                   # (M, B)
    near = np.abs(dx) <= radius
    dz = rect[:, 2:3] - loc[:, 2]
    near &= np.abs(dz) <= radius
    dy = rect[:, 1:2] - loc[:, 1]
    near &= (dy <= 0) & (dy >= -h)
    near &= valid
    pi, bi = np.nonzero(near)
    c, s = np.cos(boxes.ry[bi]).astype(np.float32), np.sin(boxes.ry[bi]).astype(np.float32)
    px, pz = dx[pi, bi], dz[pi, bi]
    lx = c * px - s * pz                                            # R_y(ry)^T (p - loc)
    lz = s * px + c * pz
    ok = (np.abs(lx) <= l[bi] / 2) & (np.abs(lz) <= w[bi] / 2)
    return pi[ok], bi[ok]


def box_labels(xyz: np.ndarray, boxes: Boxes, calib: TrackingCalib, *, image_size=(1242, 375),
               dontcare_regions: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(labels, instances) of points (N, 3) in the velodyne frame from one frame's boxes."""
    n = xyz.shape[0]
    in_fov, rect, uv = camera_fov(xyz, calib, image_size)
    labels = np.full(n, IGNORE, dtype=np.int64)
    instances = np.zeros(n, dtype=np.int64)
    idx = np.flatnonzero(in_fov)
    lab = np.zeros(idx.shape[0], dtype=np.int64)
    if len(boxes):
        if dontcare_regions and boxes.dontcare.any():
            r = boxes.box2d[boxes.dontcare].astype(np.float32)
            u, v = uv[:, 0:1], uv[:, 1:2]
            lab[((u >= r[:, 0]) & (u <= r[:, 2]) & (v >= r[:, 1]) & (v <= r[:, 3])).any(axis=1)] = IGNORE
        pi, bi = points_in_boxes(rect, boxes)
        cls = boxes.cls[bi]
        lab[pi[cls == IGNORE]] = IGNORE
        sc = cls > 0   # pairs sorted by point, then box: a point's first pair is its first box
        pts_sc, first = np.unique(pi[sc], return_index=True)
        lab[pts_sc] = cls[sc][first]
        tr = boxes.track[bi] >= 0
        pts_tr, first = np.unique(pi[tr], return_index=True)
        inst = np.zeros(idx.shape[0], dtype=np.int64)
        inst[pts_tr] = boxes.track[bi[tr][first]] + 1
        instances[idx] = inst
    labels[idx] = lab
    return labels, instances


def _resolve_split(root: Path, split: str | None) -> Path:
    if split is not None:
        if split not in SPLITS:
            raise DataError(root, f"unknown split {split!r}; splits: {', '.join(SPLITS)}")
        if not (root / split).is_dir():
            raise DataError(root / split, "split folder not found")
        return root / split
    return next((root / s for s in SPLITS if (root / s).is_dir()), root)


def _is_split_folder(path: Path) -> bool:
    """calib/ beside velodyne/ or label_02/, or velodyne/ holding sequence folders (SSSS/)."""
    if (path / "calib").is_dir() and ((path / "velodyne").is_dir() or (path / "label_02").is_dir()):
        return True
    velo = path / "velodyne"
    try:
        return velo.is_dir() and any(p.is_dir() for p in velo.iterdir())
    except PermissionError as exc:  # a velodyne/ that cannot be listed: say so, not "no known layout"
        raise cannot_read(velo, exc, "folder") from None
    except OSError:
        return False


class KittiTrackingSequence(Sequence):
    """One KITTI tracking sequence SSSS, read scan by scan."""

    def __init__(self, split_dir: Path, seq_id: str, labelled: bool):
        self.id = seq_id
        self.split_dir = split_dir
        self.labelled = labelled
        cfg = load_yaml("kitti-tracking")
        self.image_size = tuple(int(v) for v in cfg.get("image_size", (1242, 375)))
        self.dontcare_regions = bool(cfg.get("dontcare_regions", True))
        self.scans = list_frames(split_dir / "velodyne" / seq_id, (".bin",))
        self.numbers = [frame_number(p) for p in self.scans]
        self.calib = read_tracking_calib(split_dir / "calib" / f"{seq_id}.txt")
        self.point_label_dir = split_dir / "point_labels" / seq_id
        self.label_path = split_dir / "label_02" / f"{seq_id}.txt"
        self._boxes: dict[int, Boxes] | None = None
        self.poses = self._read_poses()

    def _read_poses(self) -> np.ndarray:
        path = self.split_dir / "oxts" / f"{self.id}.txt"
        if not self.scans:
            return np.zeros((0, 4, 4))
        if not path.is_file():
            if self.labelled:
                raise DataError(path, "oxts file not found (needed for the poses of a labelled split)")
            warnings.warn(f"{path}: not found; every pose of sequence {self.id} is the identity", stacklevel=3)
            return np.tile(np.eye(4), (len(self.scans), 1, 1))
        oxts = read_oxts(path)
        need = max(self.numbers) + 1
        if oxts.shape[0] < need:
            raise DataError(path, f"has {oxts.shape[0]} lines, the scans go up to frame {need - 1}")
        used = oxts[self.numbers, :6]  # lat, lon, alt, roll, pitch, yaw of the scans' frames
        if not np.isfinite(used).all():
            i = int(np.flatnonzero(~np.isfinite(used).all(axis=1))[0])
            raise DataError(path, f"line {self.numbers[i] + 1} (frame {self.numbers[i]}): a non-finite position or "
                                  "orientation (NaN or infinite); the pose of its scan would be undefined")
        poses = velodyne_poses(oxts, self.calib.Tr_imu_velo)
        return check_rigid(relative_to_first(poses[self.numbers]), path, "pose of frame", ids=self.numbers)

    def __len__(self) -> int:
        return len(self.scans)

    @property
    def has_labels(self) -> bool:
        return self.labelled

    def boxes(self, frame_no: int) -> Boxes:
        """The label_02 boxes of a frame number (read once per sequence)."""
        if self._boxes is None:
            self._boxes = read_label_02(self.label_path)
        return self._boxes.get(frame_no, _empty_boxes())

    def frame(self, index: int) -> Frame:
        path = self.scans[index]
        raw_points = read_bin(path)
        points, keep = finite_points(raw_points, path)
        number = self.numbers[index]
        scan = Scan(points=points, pose=self.poses[index], timestamp=number * 0.1, sequence=self.id, frame=number,
                    source=os.fspath(path))
        if not self.labelled:
            return Frame(scan, None, None, kept=keep)
        lpath = self.point_label_dir / f"{path.stem}.label"
        if not lpath.is_file() and (lpath.exists() or lpath.is_symlink()):
            warn_ignored(lpath, "not a regular file (a folder or a broken link): labels come from label_02 "
                                "instead", files=1)
        if lpath.is_file():
            raw = read_label(lpath, raw_points.shape[0], keep)
            cls16 = (raw & np.uint32(0xFFFF)).astype(np.int64)
            bad = (cls16 >= len(OBJECTS)) & (cls16 != LABEL_IGNORE_16)
            if bad.any():
                raise DataError(lpath, f"class id {int(cls16[bad][0])} is not one of 0..{len(OBJECTS) - 1} or 0xFFFF")
            labels = np.where(cls16 == LABEL_IGNORE_16, IGNORE, cls16)
            labels[~camera_fov(points[:, :3], self.calib, self.image_size)[0]] = IGNORE   # outside the image
            return Frame(scan, labels, (raw >> np.uint32(16)).astype(np.int64), kept=keep)
        if not self.label_path.is_file():
            raise DataError(lpath, f"label file not found (and no {self.label_path} to derive it from)")
        labels, instances = box_labels(points[:, :3], self.boxes(number), self.calib, image_size=self.image_size,
                                       dontcare_regions=self.dontcare_regions)
        return Frame(scan, labels, instances, kept=keep)


class KittiTrackingDataset(Dataset):
    """The KITTI tracking benchmark (and dtsbench's simulated benchmarks, which share its layout)."""

    format = "kitti_tracking"
    scored_field = "camera"
    classes = OBJECTS
    description = ("training/ or testing/ with velodyne/SSSS/*.bin, label_02/SSSS.txt, calib/SSSS.txt, "
                   "oxts/SSSS.txt (KITTI tracking)")

    def __init__(self, root: "str | os.PathLike[str]", classes: str | None = None, split: str | None = None):
        super().__init__(root, classes)
        if classes not in (None, "objects"):
            raise DataError(self.root, f"KITTI tracking offers the class set 'objects' only, not {classes!r}")
        self.split_dir = _resolve_split(self.root, split)
        self.split = self.split_dir.name
        velo = self.split_dir / "velodyne"
        if not velo.is_dir():
            raise DataError(velo, "folder not found: this KITTI tracking folder holds no scans")
        self.labelled = self.split != "testing" and (self.split == "training" or (self.split_dir / "label_02").is_dir()
                                                     or (self.split_dir / "point_labels").is_dir())
        try:
            self._ids = sorted(p.name for p in velo.iterdir() if p.is_dir())
        except OSError as exc:
            raise cannot_read(velo, exc, "folder") from None
        if not self._ids:
            raise DataError(velo, "no sequence folders (velodyne/SSSS/)")
        for sid in self._ids:
            calib = self.split_dir / "calib" / f"{sid}.txt"
            if not calib.is_file():
                raise DataError(calib, "calibration file not found")
            if self.labelled:
                label = self.split_dir / "label_02" / f"{sid}.txt"
                if not label.is_file() and not (self.split_dir / "point_labels" / sid).is_dir():
                    raise DataError(label, "label file not found (this split is labelled)")
        self._cache: dict[str, KittiTrackingSequence] = {}

    @classmethod
    def detect(cls, root: Path) -> bool:
        return any(_is_split_folder(root / s) for s in SPLITS) or _is_split_folder(root)

    @property
    def sequences(self) -> list[str]:
        return list(self._ids)

    def sequence(self, seq_id: str) -> KittiTrackingSequence:
        if seq_id not in self._ids:
            raise DataError(self.split_dir, f"no sequence {seq_id!r}; sequences: {', '.join(self._ids)}")
        if seq_id not in self._cache:
            self._cache[seq_id] = KittiTrackingSequence(self.split_dir, seq_id, self.labelled)
        return self._cache[seq_id]
