"""In-memory data sets and toy plugins for the benchmark engineer's tests (not a test module)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from dtsbench.datasets.base import Dataset, Frame, Sequence
from dtsbench.labels import IGNORE, OBJECTS
from dtsbench.scan import Scan

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


class ToySequence(Sequence):
    def __init__(self, seq_id: str, n_frames: int, n_points: int, seed: int, labelled=None):
        self.id = seq_id
        self.n_frames = n_frames
        self.n_points = n_points
        self.seed = seed
        self.labelled = labelled  # None: all frames labelled; else a set of labelled indices
        self.reads = 0

    def __len__(self) -> int:
        return self.n_frames

    def frame(self, index: int) -> Frame:
        if not 0 <= index < self.n_frames:
            raise IndexError(index)
        self.reads += 1
        rng = np.random.default_rng((self.seed, index))
        n = self.n_points + index  # a different count per scan: the variable length is real
        pts = rng.normal(size=(n, 4)).astype(np.float32) * 10
        pose = np.eye(4)
        pose[0, 3] = index * 1.0
        scan = Scan(pts, pose, 0.1 * index, self.id, index, source=f"toy/{self.id}/{index:06d}.bin")
        labels = None
        if self.labelled is None or index in self.labelled:
            labels = rng.integers(0, 4, size=n).astype(np.int64)
            labels[rng.random(n) < 0.1] = IGNORE
        return Frame(scan, labels, None)


class ToyDataset(Dataset):
    """Random scans with random OBJECTS labels (10% IGNORE), deterministic per (seed, frame)."""

    format = "toy"
    description = "in-memory toy"

    def __init__(self, n_seqs=2, n_frames=4, n_points=500, labelled=None, root="toy"):
        super().__init__(root)
        self._seqs = {f"{i:04d}": ToySequence(f"{i:04d}", n_frames, n_points, i, labelled) for i in range(n_seqs)}

    @classmethod
    def detect(cls, root: Path) -> bool:
        return False

    @property
    def classes(self):
        return OBJECTS

    @property
    def sequences(self):
        return list(self._seqs)

    def sequence(self, seq_id: str):
        return self._seqs[seq_id]


class ConstantFuser:
    """Always predicts one class (to test scores that are not 1.0)."""

    name = "constant"

    def __init__(self, label: int = 1):
        self.label = int(label)

    def reset(self):
        pass

    def update(self, scan, probs):
        out = np.zeros_like(probs)
        out[:, self.label] = 1.0
        return out


class RandomFuser:
    """Random scores, seeded per sequence."""

    name = "random"

    def __init__(self, seed: int = 0):
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def reset(self):
        self.rng = np.random.default_rng(self.seed)

    def update(self, scan, probs):
        return self.rng.random(probs.shape).astype(np.float32)


# -- tiny data sets on disk ---------------------------------------------------------------------
def _front_points(rng, n: int) -> np.ndarray:
    """Points in front of the sensor (inside the camera's view), x y z intensity."""
    x = rng.uniform(5.0, 30.0, n)
    y = rng.uniform(-0.3, 0.3, n) * x
    z = rng.uniform(-1.5, 0.5, n)
    return np.stack([x, y, z, rng.uniform(0, 1, n)], axis=1).astype(np.float32)


def write_kitti_tracking(root: Path, n_seqs: int = 2, n_frames: int = 3, n_points: int = 400, seed: int = 0,
                         labelled: bool = True) -> Path:
    """A KITTI tracking folder (velodyne, calib, oxts, point_labels) of random front-view points."""
    from dtsbench.sim.kitti_format import calib_text, oxts_records, oxts_text

    rng = np.random.default_rng(seed)
    split = root / "training"
    for s in range(n_seqs):
        sid = f"{s:04d}"
        (split / "velodyne" / sid).mkdir(parents=True, exist_ok=True)
        (split / "calib").mkdir(parents=True, exist_ok=True)
        (split / "oxts").mkdir(parents=True, exist_ok=True)
        (split / "calib" / f"{sid}.txt").write_text(calib_text())
        poses = np.tile(np.eye(4), (n_frames, 1, 1))
        poses[:, 0, 3] = np.arange(n_frames) * 0.8
        (split / "oxts" / f"{sid}.txt").write_text(oxts_text(oxts_records(poses)))
        if labelled:
            (split / "point_labels" / sid).mkdir(parents=True, exist_ok=True)
        for f in range(n_frames):
            pts = _front_points(rng, n_points + f)
            pts.tofile(split / "velodyne" / sid / f"{f:06d}.bin")
            if labelled:
                cls = rng.integers(0, 4, len(pts)).astype(np.uint32)
                inst = np.where(cls > 0, rng.integers(1, 4, len(pts)), 0).astype(np.uint32)
                ((inst << np.uint32(16)) | cls).astype("<u4").tofile(split / "point_labels" / sid / f"{f:06d}.label")
    return root


SEMANTIC_KITTI_IDS = np.array([0, 10, 30, 31, 40, 50, 70, 252, 1], dtype=np.uint32)  # raw ids incl. moving-car 252


def write_semantic_kitti(root: Path, n_seqs: int = 2, n_frames: int = 3, n_points: int = 400, seed: int = 0,
                         unlabelled_from: int | None = None) -> Path:
    """A SemanticKITTI folder with random points and raw labels; frames >= unlabelled_from have none."""
    rng = np.random.default_rng(seed)
    for s in range(n_seqs):
        folder = root / "sequences" / f"{s:02d}"
        (folder / "velodyne").mkdir(parents=True, exist_ok=True)
        (folder / "labels").mkdir(parents=True, exist_ok=True)
        (folder / "calib.txt").write_text("Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
        (folder / "poses.txt").write_text("".join(f"1 0 0 {0.5 * f} 0 1 0 0 0 0 1 0\n" for f in range(n_frames)))
        for f in range(n_frames):
            pts = _front_points(rng, n_points + f)
            pts.tofile(folder / "velodyne" / f"{f:06d}.bin")
            if unlabelled_from is None or f < unlabelled_from:
                raw = rng.choice(SEMANTIC_KITTI_IDS, len(pts))
                raw = raw | (rng.integers(0, 5, len(pts)).astype(np.uint32) << np.uint32(16))
                raw.astype("<u4").tofile(folder / "labels" / f"{f:06d}.label")
    return root
