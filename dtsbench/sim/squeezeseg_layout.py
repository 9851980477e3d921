"""Simulated scans in the SqueezeSeg layout: ``lidar_2d/<drive>_<frame>.npy`` and ``ImageSet/<list>.txt``.

``write_lidar_2d`` projects the frames of KITTI-tracking roots (the simulator's own output) to the
squeezeseg view (64 x 512, 90 deg to the front) and writes them as the set's 64 x 512 x 6 images
(x, y, z, intensity, range, label), one ImageSet list per root. As in SqueezeSeg's own data, a
pixel whose point has no ground truth (outside the camera image) is labelled 0 (unknown, read
as background). A drive is ``sim-<list>-<SSSS>``; the layout is complete once ``.complete``
exists (written last), and a complete one is reused as it is.
"""
from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Mapping

import numpy as np

MARKER = ".complete"


def write_lidar_2d(out: "str | os.PathLike[str]", lists: Mapping[str, "str | os.PathLike[str]"],
                   max_frames: int | None = None) -> Path:
    """Write ``out/lidar_2d`` and ``out/ImageSet/<name>.txt`` for each ``name -> KITTI root`` of
    ``lists`` (at most ``max_frames`` evenly spaced frames of each sequence); returns ``out``."""
    from dtsbench.datasets.base import open_dataset
    from dtsbench.projection import get_view, project
    from dtsbench.runtime.atomic import atomic_write_bytes, atomic_write_text

    out, view = Path(out), get_view("squeezeseg")
    if (out / MARKER).is_file():
        return out
    for name, root in lists.items():
        stems = []
        ds = open_dataset(root, format="kitti_tracking")
        for seq_id in ds.sequences:
            seq = ds.sequence(seq_id)
            n = len(seq) if max_frames is None else min(len(seq), max_frames)
            for i in np.unique(np.linspace(0, len(seq) - 1, n).round().astype(int)):
                fr = seq.frame(int(i))
                proj = project(fr.scan.points, view)
                labels = np.maximum(proj.scatter(fr.labels, fill=0), 0).astype(np.float32)
                stem = f"sim-{name}-{seq_id}_{int(fr.scan.frame):010d}"
                buf = io.BytesIO()
                np.save(buf, np.ascontiguousarray(np.dstack([proj.image, labels]), dtype=np.float32))
                atomic_write_bytes(out / "lidar_2d" / f"{stem}.npy", buf.getvalue())
                stems.append(stem)
        atomic_write_text(out / "ImageSet" / f"{name}.txt", "".join(s + "\n" for s in stems))
    atomic_write_text(out / MARKER, "\n".join(lists) + "\n")
    return out
