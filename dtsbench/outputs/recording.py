"""A run as a Rerun recording (``evaluate --rerun`` / ``render --rerun``): watch the labels over time in 3-D.

Written headless to an ``.rrd`` file on the timelines ``scan`` and ``time``; the entities are listed
in ``docs/robots.md``.
"""
from __future__ import annotations

import os
import tempfile
from contextlib import suppress
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from dtsbench.errors import DtsbenchError, OutputError
from dtsbench.fusers.association import associate
from dtsbench.labels import ClassSet
from dtsbench.metrics.confusion import ConfusionMatrix, scored_classes
from dtsbench.runtime.atomic import output_folder, replaceable

FLIP_COLOR = (220, 0, 0)
RADIUS = 0.03
UNSCORED_COLOR = (200, 200, 190)


def require_rerun():
    """The ``rerun`` module, or a one-line error naming the optional dependency group."""
    try:
        import rerun
    except ImportError:
        raise DtsbenchError("--rerun needs the optional dependency group 'viewer': "
                            "pip install 'dtsbench[viewer]' (the rerun-sdk package)") from None
    return rerun


def _entity(name: str) -> str:
    """A sequence or fuser name as one entity-path part."""
    return "".join(c if (c.isalnum() or c in "-_.") else "_" for c in str(name)) or "_"


class RerunRecorder:
    """Logs each scan of a run (points by row, flips, pose, per-scan IoU and flip rate) to an .rrd file."""

    name = "rerun"
    in_process = True   # one recording, in scan order: the run stays in this process

    def __init__(self, path: "str | os.PathLike[str]"):
        self.rr = rr = require_rerun()
        self.path = Path(path)
        replaceable(self.path)
        output_folder(self.path.parent)
        # written beside the target and moved over it by close(): a failed run leaves the old one
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp.rrd", dir=self.path.parent)
            os.close(fd)
        except OSError as exc:
            raise OutputError(self.path, f"cannot be written: {exc.strerror or exc}") from None
        self._tmp, self.keep_old = Path(tmp), False
        self.rec = rr.RecordingStream("dtsbench")
        self.rec.save(os.fspath(self._tmp))
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)  # the sensor frame: x ahead, z up
        self.sequence, self.classes, self._prev = "", None, None  # _prev: (scan, {row: labels})

    def resume(self, done: list[str], todo: list[str]) -> None:
        """A resumed run (``done`` finished before): with nothing left ``todo`` the existing recording
        is kept; otherwise refused, since the new one would hold only ``todo``."""
        if not todo and self.path.is_file():
            self.keep_old = True
            return
        if done:
            raise OutputError(self.path, f"a resumed run records only the sequences it computes: "
                                         f"{', '.join(done)} finished before and would be missing; give a new "
                                         "--out to record every sequence")

    def reset(self, sequence: str, classes: ClassSet, fusers) -> None:
        self.sequence, self.classes, self._prev = str(sequence), classes, None
        rr = self.rr
        infos = [rr.AnnotationInfo(id=i, label=n, color=tuple(int(round(255 * c)) for c in col))
                 for i, (n, col) in enumerate(zip(classes.names, classes.color_array()))]
        infos.append(rr.AnnotationInfo(id=len(classes.names), label="unscored", color=UNSCORED_COLOR))
        self.rec.log(f"world/{_entity(self.sequence)}", rr.AnnotationContext(infos), static=True)

    def update(self, out) -> None:
        self.window_scan(out, True)

    def window_scan(self, out, drawn: bool) -> None:
        """Log a scan (``drawn``), or remember it as the previous scan only (a warm-up scan)."""
        seg = np.argmax(out.step.probs, axis=1) if len(out.scan) else np.zeros(0, np.int64)
        if drawn:
            self.log_scan(out.scan, out.frame.labels, seg, out.step.labels)
        else:
            self._prev = (out.scan, self._rows(seg, out.step.labels))

    @staticmethod
    def _rows(segmenter: np.ndarray, fused: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {"segmenter": np.asarray(segmenter), **{f"fused/{_entity(f)}": np.asarray(v) for f, v in fused.items()}}

    def _ids(self, labels: np.ndarray) -> np.ndarray:
        c = len(self.classes.names)
        lab = np.asarray(labels, np.int64)
        return np.where((lab < 0) | (lab >= c), c, lab).astype(np.uint16)  # IGNORE too: "unscored"

    def log_scan(self, scan, ground_truth: np.ndarray | None, segmenter: np.ndarray,
                 fused: Mapping[str, np.ndarray]) -> None:
        """Log one scan: pose, ground truth, segmenter and fused labels, flips, IoU and flip rate."""
        rr = self.rr
        if self.classes is None:
            raise DtsbenchError("RerunRecorder.reset(sequence, classes, fusers) must come before the first scan")
        seq = _entity(self.sequence)
        ego = f"world/{seq}/ego"
        self.rec.set_time("scan", sequence=int(scan.frame))
        self.rec.set_time("time", duration=float(scan.timestamp))
        pose = np.asarray(scan.pose, np.float64)
        self.rec.log(ego, rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
        xyz = np.ascontiguousarray(scan.points[:, :3], dtype=np.float32)
        if ground_truth is not None:
            self.rec.log(f"{ego}/ground_truth", rr.Points3D(xyz, class_ids=self._ids(ground_truth), radii=RADIUS))
        rows = self._rows(segmenter, fused)
        for row, labels in rows.items():
            self.rec.log(f"{ego}/{row}", rr.Points3D(xyz, class_ids=self._ids(labels), radii=RADIUS))
        match = associate(self._prev[0], scan) if self._prev is not None and len(scan) and len(self._prev[0]) else None
        scored = scored_classes(self.classes)
        for row, labels in rows.items():
            name = row.rsplit("/", 1)[-1]
            flipped = np.zeros(len(scan), bool)
            linked = 0
            prev_labels = None if self._prev is None else self._prev[1].get(row)
            if match is not None and prev_labels is not None:
                ok = match >= 0
                linked = int(ok.sum())
                flipped[ok] = prev_labels[match[ok]] != labels[ok]
            self.rec.log(f"{ego}/flips/{_entity(name)}", rr.Points3D(xyz[flipped], colors=FLIP_COLOR,
                                                                       radii=2 * RADIUS))
            if linked:
                self.rec.log(f"metrics/{seq}/flip_rate/{_entity(name)}", rr.Scalars(float(flipped.sum()) / linked))
            if ground_truth is not None and len(scan):
                m = ConfusionMatrix(len(self.classes.names)).update(ground_truth, labels).miou(scored)
                if np.isfinite(m):
                    self.rec.log(f"metrics/{seq}/iou/{_entity(name)}", rr.Scalars(float(m)))
        self._prev = (scan, rows)

    def close(self) -> None:
        """Flush everything and move the recording over the target (complete on return)."""
        if self.rec is None:
            return
        self._stop()
        if self.keep_old:
            self.discard()
            return
        replaceable(self.path)
        try:
            os.replace(self._tmp, self.path)
        except OSError as exc:
            self.discard()
            raise OutputError(self.path, f"cannot be written: {exc.strerror or exc}") from None

    def discard(self) -> None:
        """Stop recording and drop what was recorded (a failed run): the target is left as it was."""
        self._stop()
        with suppress(OSError):
            self._tmp.unlink()

    def _stop(self) -> None:
        if self.rec is None:
            return
        try:
            self.rec.flush(blocking=True)
        except TypeError:  # older SDKs: flush() without arguments
            self.rec.flush()
        with suppress(AttributeError):
            self.rec.disconnect()
        self.rec = None

    def __enter__(self) -> "RerunRecorder":
        return self

    def __exit__(self, kind, *exc) -> None:
        self.discard() if kind is not None else self.close()


def read_recording(path: "str | os.PathLike[str]") -> dict[str, Any]:
    """What an .rrd holds, read through ``rerun.chunk.RrdReader``: {"entities": {entity path: {"rows":
    rows on the ``scan`` timeline, "components": [names], "scans": sorted scan numbers}}, "static":
    [entity paths logged static], "application_id": ...}."""
    require_rerun()
    from rerun.chunk import RrdReader
    reader = RrdReader(os.fspath(path))
    recs = reader.recordings()
    if not recs:
        raise DtsbenchError(f"{path}: no recording in the file")
    out: dict[str, Any] = {"entities": {}, "static": [], "application_id": recs[0].application_id}
    for chunk in reader.stream(store=recs[0]):
        ent = chunk.entity_path
        if chunk.is_static:
            out["static"].append(ent)
            continue
        if "scan" not in chunk.timeline_names:
            continue
        batch = chunk.to_record_batch()
        info = out["entities"].setdefault(ent, {"rows": 0, "components": set(), "scans": []})
        info["rows"] += chunk.num_rows
        info["components"].update(n for n in batch.schema.names if ":" in n)
        info["scans"].extend(int(v) for v in batch.column("scan").to_pylist())
    for info in out["entities"].values():
        info["components"] = sorted(info["components"])
        info["scans"] = sorted(info["scans"])
    return out
