"""Pseudo-labels for unlabelled scans (``dtsbench train --unlabelled``): a teacher agent labels them.

The teacher (segmenter + temporal fuser) streams through every scan in order; its fused labels
become the targets of the scans without ground truth only, IGNORE below ``min_confidence``.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from dtsbench.errors import DtsbenchError
from dtsbench.labels import IGNORE, OBJECTS


@dataclass
class PseudoFrame:
    """One teacher-labelled scan: points (N, 4) in the sensor frame, labels (N,) int8 with IGNORE."""

    points: np.ndarray
    labels: np.ndarray
    origin: tuple[str, int]
    confidence: np.ndarray = field(repr=False, default=None)


def teacher_frames(data: "str | os.PathLike[str]", teacher: str = "projection", fuser: str = "bayes",
                   min_confidence: float = 0.6, progress: bool = False) -> Iterator[PseudoFrame]:
    """Stream a data set through the teacher agent (objects class set); yield its frames without ground truth."""
    from dtsbench.agent import build_agent
    from dtsbench.datasets.base import open_dataset
    from dtsbench.evaluation.loop import run
    from dtsbench.evaluation.plan import Plan
    from dtsbench.runtime.progress import progress_bar
    agent = build_agent(teacher, [fuser])
    classes = getattr(agent.segmenter, "classes", OBJECTS)
    if tuple(getattr(classes, "names", classes)) != OBJECTS.names:
        raise DtsbenchError(f"teacher {teacher!r} predicts {classes}; pseudo-labels need the objects set")
    ds = open_dataset(data, classes="objects")
    name = os.path.basename(os.path.normpath(os.fspath(data)))
    for seq_id in ds.sequences:
        seq = ds.sequence(seq_id)
        with progress_bar(total=len(seq), desc=f"teacher on {name}/{seq_id}", disable=not progress, leave=False) as bar:
            for out in run(agent, seq, plan=Plan("serial", 1, None)):
                bar.update(1)
                if out.frame.labels is not None:
                    continue              # a labelled frame: for checking, never for fitting
                fused = out.step.fused[fuser]
                lab = fused.argmax(axis=1).astype(np.int8)
                conf = fused.max(axis=1)
                lab[conf < min_confidence] = IGNORE
                yield PseudoFrame(np.array(out.scan.points), lab, (f"{name}/{seq_id}", int(out.scan.frame)), conf)


def rotate_yaw(points: np.ndarray, yaw_deg: float) -> np.ndarray:
    """The points turned by ``yaw_deg`` about the sensor's z axis (intensity kept)."""
    c, s = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
    out = points.copy()
    out[:, 0] = c * points[:, 0] - s * points[:, 1]
    out[:, 1] = s * points[:, 0] + c * points[:, 1]
    return out


def yaw_views(frames, yaws_deg) -> Iterator[tuple[np.ndarray, np.ndarray, tuple[str, int]]]:
    """(points, labels, origin) triples for ``data.project_frames``: every frame at every yaw."""
    for fr in frames:
        for yaw in yaws_deg:
            pts = fr.points if yaw == 0 else rotate_yaw(fr.points, float(yaw))
            yield pts, fr.labels, (f"{fr.origin[0]}@{yaw:g}", fr.origin[1])
