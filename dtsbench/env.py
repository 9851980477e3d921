"""The stream: a Gymnasium environment that hands an agent one LiDAR scan per step (``docs/gymnasium.md``).

Importing this module registers one id per installed reader (``dtsbench/KittiTracking-v0``, ...)
and ``dtsbench/Synthetic-v0``. Ground truth is never observed: ``env.unwrapped.ground_truth`` gives it.
"""
from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from dtsbench import plugins
from dtsbench.datasets.base import open_dataset
from dtsbench.errors import DataError, DtsbenchError
from dtsbench.evaluation.loop import stream
from dtsbench.metrics.confusion import ConfusionMatrix, iou_of, mean_present
from dtsbench.scan import Scan

DEFAULT_MAX_POINTS = 2 ** 18
"""Observation capacity: 262,144 points (an HDL-64E sweep holds about 120,000)."""
COORD_LIMIT = 1.0e6
"""Bound of the points box (metres / intensity units): finite, so the space can be sampled."""
POSE_LIMIT = 1.0e9


class StreamEnv(gym.Env):
    """One sequence of a data set as a Gymnasium environment (see the module docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, path: str | os.PathLike[str] | None = None, sequence: str | None = None, *,
                 format: str | None = None, classes: str | None = None, dataset: Any = None,
                 max_points: int = DEFAULT_MAX_POINTS, max_frames: int | None = None):
        super().__init__()
        if dataset is None:
            if path is None:
                raise DtsbenchError("StreamEnv needs path= (a data set folder) or dataset=")
            dataset = open_dataset(path, format=format, classes=classes)
        self.dataset, self.classes = dataset, dataset.classes
        seqs, root = list(dataset.sequences), getattr(dataset, "root", None)
        if not seqs:
            raise DataError(root, "the data set holds no sequences")
        sequence = str(seqs[0] if sequence is None else sequence)
        if sequence not in seqs:
            raise DataError(root, f"no sequence {sequence!r}; it holds {', '.join(seqs)}")
        self.sequence_id = sequence
        self.sequence = dataset.sequence(sequence)
        self.num_frames = len(self.sequence) if max_frames is None else min(len(self.sequence), int(max_frames))
        if self.num_frames < 1:
            raise DataError(root, f"sequence {sequence!r} has no scans")
        self.max_points = int(max_points)
        c = self.classes.num_classes
        self.observation_space = spaces.Dict({
            "points": spaces.Box(-COORD_LIMIT, COORD_LIMIT, shape=(self.max_points, 4), dtype=np.float32),
            "num_points": spaces.Discrete(self.max_points + 1),
            "pose": spaces.Box(-POSE_LIMIT, POSE_LIMIT, shape=(4, 4), dtype=np.float64),
            "timestamp": spaces.Box(0.0, POSE_LIMIT, shape=(1,), dtype=np.float64)})
        self.action_space = spaces.MultiDiscrete(np.full(self.max_points, c, dtype=np.int64))
        self.confusion = ConfusionMatrix(c)
        self._index, self._frames = 0, iter(())
        self._frame = None  # None: no sequence in progress (before reset, after the last scan)
        self._last_pose, self._last_ts = np.eye(4), 0.0

    @staticmethod
    def scan_from_obs(obs: dict[str, Any], sequence: str = "", frame: int = 0) -> Scan:
        """The Scan an observation stands for (the padding cut off)."""
        n = int(obs["num_points"])
        return Scan(points=np.asarray(obs["points"][:n], dtype=np.float32),
                    pose=np.asarray(obs["pose"], dtype=np.float64),
                    timestamp=float(np.asarray(obs["timestamp"]).reshape(-1)[0]), sequence=sequence, frame=frame)

    @property
    def ground_truth(self) -> np.ndarray | None:
        """The current scan's labels: for the diagnostic oracle only, never part of an observation."""
        return None if self._frame is None else self._frame.labels

    def _load(self) -> None:
        _, frame, _ = next(self._frames)
        n = len(frame.scan)
        if n > self.max_points:
            raise DataError(frame.scan.source, f"scan has {n} points, more than the environment's max_points="
                                               f"{self.max_points}; make the environment with a larger max_points")
        if n and float(np.abs(frame.scan.points).max()) > COORD_LIMIT:
            raise DataError(frame.scan.source, f"scan has a coordinate or intensity beyond +-{COORD_LIMIT:g}")
        self._frame = frame

    def _obs(self) -> dict[str, Any]:
        points = np.zeros((self.max_points, 4), dtype=np.float32)
        n = 0
        if self._frame is not None:
            scan = self._frame.scan
            n = len(scan)
            points[:n] = scan.points
            self._last_pose, self._last_ts = scan.pose.copy(), float(scan.timestamp)
        return {"points": points, "num_points": n, "pose": self._last_pose.copy(),
                "timestamp": np.array([max(self._last_ts, 0.0)], dtype=np.float64)}

    def _info(self, frame, **extra: Any) -> dict[str, Any]:
        return {"frame": self._index, "sequence": self.sequence_id, "num_points": len(frame.scan),
                "has_labels": frame.labels is not None, **extra}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start the sequence again at its first scan (``options={"start": k}`` starts at k)."""
        super().reset(seed=seed)
        start = int((options or {}).get("start", 0))
        if not 0 <= start < self.num_frames:
            raise DtsbenchError(f"reset start={start} outside 0..{self.num_frames - 1}")
        self._index = start
        self.confusion.reset()
        self._frames = stream(self.sequence, start, self.num_frames)
        self._load()
        return self._obs(), self._info(self._frame)

    def step(self, action: Any):
        frame = self._frame
        if frame is None:
            raise DtsbenchError("the sequence has ended: call reset() before step()")
        n = len(frame.scan)
        act = np.asarray(action)
        if act.ndim != 1 or act.shape[0] not in (n, self.max_points):
            raise DtsbenchError(f"action must hold one class id per point: ({n},) or ({self.max_points},), "
                                f"got {act.shape}")
        labels = act[:n].astype(np.int64, copy=False)
        c = self.classes.num_classes
        if n and (labels.min() < 0 or labels.max() >= c):
            raise DtsbenchError(f"action ids must be in 0..{c - 1}")
        reward, cm = 0.0, np.zeros((c, c), dtype=np.int64)
        if frame.labels is not None:
            cm = self.confusion.counts(frame.labels, labels)
            self.confusion.matrix += cm
            reward = float(np.nan_to_num(mean_present(iou_of(cm)), nan=0.0))
        info = self._info(frame, confusion=cm)
        self._index += 1
        terminated = self._index >= self.num_frames
        if terminated:
            self._frame = None
        else:
            self._load()
        return self._obs(), reward, terminated, False, info


def _synthetic_env(sequence: str | None = None, *, benchmark: str | None = None, split: str = "test",
                   path: str | os.PathLike[str] | None = None, **kwargs: Any) -> StreamEnv:
    """The embedded simulated benchmark (generated into the cache on first use)."""
    if path is None:
        from dtsbench.sim.benchmark import DEFAULT_BENCHMARK, benchmark_path
        path = benchmark_path(benchmark or DEFAULT_BENCHMARK, split, progress=False)
    kwargs.setdefault("format", "kitti_tracking")
    return StreamEnv(path, sequence, **kwargs)


def env_ids() -> dict[str, str | None]:
    """Gymnasium id -> reader (entry-point name) for every installed reader, and the embedded
    benchmark's id (reader None): the id names the reader's class without ``Dataset``."""
    ids: dict[str, str | None] = {}
    for name, ep in sorted(plugins.available("datasets").items()):
        cls_name = ep.value.rpartition(":")[2].rpartition(".")[2]
        ids[f"dtsbench/{cls_name.removesuffix('Dataset') or name}-v0"] = name
    ids["dtsbench/Synthetic-v0"] = None
    return ids


def register_envs() -> None:
    """Register every id (idempotent; runs on ``import dtsbench.env``)."""
    for env_id, fmt in env_ids().items():
        if env_id not in gym.registry:
            entry = "dtsbench.env:_synthetic_env" if fmt is None else "dtsbench.env:StreamEnv"
            gym.register(id=env_id, entry_point=entry, kwargs=None if fmt is None else {"format": fmt})


register_envs()
