"""Pictures of scans (PNG, headless): the range-image strip of the paper's Figure 1 and a bird's-eye view.

Each function takes plain arrays, writes one PNG atomically and returns its path; ``draw_window``
draws a ``Window`` (filled by ``dtsbench.evaluation.evaluate.render_window``) as ``strip.png`` and
``bev.png``. Class colours come from the class set; wrong points are red, unscored ones pale.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from dtsbench.runtime.atomic import atomic_write_with
from dtsbench.labels import IGNORE, OBJECTS, ClassSet
from dtsbench.projection import get_view, project

WRONG = (0.86, 0.0, 0.0)  # a wrongly labelled point
UNSCORED = (0.91, 0.91, 0.88)  # ground truth IGNORE, in the range images
UNSCORED_BEV = (0.80, 0.77, 0.66)  # the same seen from above (UNSCORED would vanish on white)
EMPTY = (1.0, 1.0, 1.0)  # a range-image pixel with no return
MISSED = (0.0, 0.0, 0.0)  # no label in time (streaming), or a class id outside the set


def pyplot():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig, path: str | os.PathLike[str], dpi: int = 100) -> Path:
    """Write ``fig`` as a PNG atomically (temp file in the same folder, then ``os.replace``)."""
    try:
        return atomic_write_with(path, lambda tmp: fig.savefig(tmp, format="png", dpi=dpi))
    finally:
        pyplot().close(fig)


def class_palette(classes: ClassSet) -> np.ndarray:
    """(C + 3, 3) colours: the classes, then WRONG, UNSCORED, MISSED (index C, C+1, C+2)."""
    return np.vstack([classes.color_array(), WRONG, UNSCORED, MISSED]).astype(np.float64)


def point_color_index(labels: np.ndarray, gt: np.ndarray | None, classes: ClassSet, errors: bool) -> np.ndarray:
    """(N,) index into ``class_palette``: a class colour, or WRONG / UNSCORED / MISSED. ``errors``
    True colours a prediction against ``gt`` (wrong = red), False colours ``labels`` by class."""
    c = len(classes)
    labels = np.asarray(labels, dtype=np.int64)
    idx = np.where((labels >= 0) & (labels < c), labels, c + 2)
    if gt is None:
        return np.where(labels == IGNORE, c + 1, idx)
    gt = np.asarray(gt, dtype=np.int64)
    if errors:
        idx = np.where(labels != gt, c, idx)
    return np.where(gt == IGNORE, c + 1, idx)


def range_image_rgb(points: np.ndarray, color_index: np.ndarray, palette: np.ndarray, view) -> np.ndarray:
    """(H, W, 3) image: each pixel in the colour of the point that owns it (nearest), EMPTY where none."""
    idx = project(np.asarray(points), view).scatter(np.asarray(color_index, dtype=np.int64), fill=-1)
    rgb = np.full(idx.shape + (3,), EMPTY, dtype=np.float64)
    rgb[idx >= 0] = palette[idx[idx >= 0]]
    return rgb


def _legend(fig, classes: ClassSet, extra: Sequence[tuple[str, tuple]]) -> None:
    from matplotlib.patches import Patch
    handles = [Patch(color=col, label=name) for name, col in [*zip(classes.names, classes.colors), *extra]]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), frameon=False, fontsize=9,
               bbox_to_anchor=(0.5, 0.0))


def _accuracy(pred: np.ndarray, gt: np.ndarray | None, wrong: str = "wrong") -> str:
    keep = None if gt is None else np.asarray(gt) != IGNORE
    if keep is None or not keep.any():
        return ""
    return f"{int(np.count_nonzero(np.asarray(pred)[keep] != np.asarray(gt)[keep]))} {wrong}"


def scored_window(points: Sequence[np.ndarray], ground_truth: Sequence[np.ndarray | None], view,
                  margin: int = 2) -> tuple[int, int, int, int]:
    """(row0, row1, col0, col1): the range-image window that holds every scored point of the scans
    (ground truth not IGNORE), ``margin`` pixels wider, within the view; the whole view when none."""
    v = get_view(view)
    r0, r1, c0, c1 = v.height, 0, v.width, 0
    for pts, gt in zip(points, ground_truth):
        if gt is None or len(pts) == 0:
            continue
        proj = project(np.asarray(pts), v)
        keep = (np.asarray(gt) != IGNORE) & (proj.rows >= 0)
        if keep.any():
            rows, cols = proj.rows[keep], proj.cols[keep]
            r0, r1 = min(r0, int(rows.min())), max(r1, int(rows.max()) + 1)
            c0, c1 = min(c0, int(cols.min())), max(c1, int(cols.max()) + 1)
    if r1 <= r0 or c1 <= c0:
        return 0, v.height, 0, v.width
    return max(0, r0 - margin), min(v.height, r1 + margin), max(0, c0 - margin), min(v.width, c1 + margin)


def figure_strip(points: Sequence[np.ndarray], ground_truth: Sequence[np.ndarray | None],
                 predictions: Mapping[str, Sequence[np.ndarray]], path: str | os.PathLike[str], *,
                 classes: ClassSet = OBJECTS, view="kitti-tracking", frames: Sequence[int] | None = None,
                 title: str | None = None, row_stretch: float = 1.6, crop: bool = True, scale: float = 2.0) -> Path:
    """The paper's Figure 1: one row per scan, one column per labelling (ground truth, then each of ``predictions``:
    column title -> per scan (N,) labels, wrong points red). ``crop`` cuts every panel to ``scored_window``;
    ``scale``: screen pixels per range-image column (at 100 dpi), ``row_stretch`` times that per row."""
    plt = pyplot()
    v = get_view(view)
    n = len(points)
    if n == 0:
        raise ValueError("figure_strip needs at least one scan")
    if len(ground_truth) != n or any(len(p) != n for p in predictions.values()):
        raise ValueError("every row needs one labelling per scan")
    palette = class_palette(classes)
    cols = [("ground truth", None)] * any(g is not None for g in ground_truth) + list(predictions.items())
    r0, r1, c0, c1 = scored_window(points, ground_truth, v) if crop else (0, v.height, 0, v.width)
    panel_w = (c1 - c0) * scale / 100.0
    panel_h = (r1 - r0) * row_stretch * scale / 100.0
    left, right, gap_w, gap_h, bottom = 0.9, 0.1, 0.12, 0.3, 0.45
    head = 0.45 + (0.35 if title else 0.0)  # column titles (two lines), then the figure's title
    fig_w = left + len(cols) * (panel_w + gap_w) - gap_w + right
    fig_h = head + n * (panel_h + gap_h) + bottom
    fig, axes = plt.subplots(n, len(cols), figsize=(fig_w, fig_h), squeeze=False)
    fig.subplots_adjust(left=left / fig_w, right=1 - right / fig_w, top=1 - (head + gap_h) / fig_h,
                        bottom=bottom / fig_h, wspace=gap_w / panel_w, hspace=gap_h / panel_h)
    for k in range(n):
        gt = ground_truth[k]
        for j, (name, labelling) in enumerate(cols):
            ax = axes[k, j]
            if labelling is None:  # a scan without ground truth in a window with some: all "not scored"
                shown = gt if gt is not None else np.full(len(points[k]), IGNORE, np.int64)
                ci, note = point_color_index(shown, None, classes, errors=False), ""
            else:
                ci, note = point_color_index(labelling[k], gt, classes, errors=True), _accuracy(labelling[k], gt)
            ax.imshow(range_image_rgb(points[k], ci, palette, v)[r0:r1, c0:c1], interpolation="nearest",
                      aspect=row_stretch)
            ax.set(xticks=[], yticks=[])
            for sp in ax.spines.values():
                sp.set_linewidth(0.5)
            if k == 0:
                ax.annotate(name.replace("\n", " "), (0.5, 1.0), xycoords="axes fraction",
                            xytext=(0, 0.3 * 72), textcoords="offset points", ha="center", va="bottom",
                            fontsize=10, fontweight="bold")
            ax.set_title(note, fontsize=9, pad=2)
            if j == 0:
                label = f"frame {frames[k]}" if frames is not None else f"scan {k + 1}"
                ax.set_ylabel(label, fontsize=10, rotation=0, ha="right", va="center", labelpad=6)
    if title:
        fig.suptitle(title, fontsize=11, y=1 - 0.1 / fig_h, va="top")
    _legend(fig, classes, [("wrong", WRONG), ("not scored", UNSCORED)])
    return save_figure(fig, path)


def figure_bev(points: np.ndarray, ground_truth: np.ndarray | None, prediction: np.ndarray,
               path: str | os.PathLike[str], *, classes: ClassSet = OBJECTS,
               extent: tuple[float, float, float, float] | None = None, title: str | None = None,
               show_errors: bool = True, names: tuple[str, str, str] = ("ground truth", "prediction", "errors"),
               wrong: str = "wrong") -> Path:
    """A bird's-eye view of one scan coloured by class: ground truth beside the prediction (and, with
    ``show_errors``, the wrong points in red). ``extent``: (x_min, x_max, y_min, y_max) metres in the sensor
    frame; default the scored points' bounding box with a margin, within 60 m. ``names``: the three panels'
    titles and ``wrong`` the word for a point that differs from the first (another reference than the ground
    truth: a network's labels beside the fused ones, say)."""
    plt = pyplot()
    xy = np.asarray(points)[:, :2]
    pred = np.asarray(prediction, dtype=np.int64)
    gt = None if ground_truth is None else np.asarray(ground_truth, dtype=np.int64)
    if extent is None:
        ref = xy if gt is None or not (gt != IGNORE).any() else xy[gt != IGNORE]
        lo = np.maximum(np.percentile(ref, 0.5, axis=0) - 3.0, -60.0)
        hi = np.minimum(np.percentile(ref, 99.5, axis=0) + 3.0, 60.0)
        extent = (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))
    x0, x1, y0, y1 = extent
    inside = (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
    palette = class_palette(classes)
    panels = []
    if gt is not None:
        panels.append((0, point_color_index(gt, None, classes, errors=False)))
    panels.append((1, point_color_index(pred, None, classes, errors=False)))
    if gt is not None and show_errors:
        panels.append((2, np.where(gt == IGNORE, len(classes) + 1,
                                   np.where(pred == gt, 0, len(classes)))))  # grey / red
    w_in = float(np.clip(4.2 * (y1 - y0) / max(x1 - x0, 1e-6), 2.5, 6.0))
    fig, axes = plt.subplots(1, len(panels), figsize=(w_in * len(panels) + 0.4, 5.0), squeeze=False)
    c = len(classes)
    palette[c + 1] = UNSCORED_BEV
    for ax, (panel, ci) in zip(axes[0], panels):
        # not scored first, then background; objects and errors on top, larger
        is_obj = (ci >= 1) & (ci != c + 1) if panel != 2 else (ci == c)
        for mask, size in ((inside & (ci == c + 1), 1.2), (inside & ~is_obj & (ci != c + 1), 1.6),
                           (inside & is_obj, 3.0)):
            # -y on the horizontal axis: the sensor's left is on the left, x forward up
            ax.scatter(-xy[mask, 1], xy[mask, 0], s=size, c=palette[ci[mask]], marker=".",
                       linewidths=0, rasterized=True)
        ax.plot([0], [0], marker="^", color="k", markersize=5)
        ax.set(xlim=(-y1, -y0), ylim=(x0, x1), aspect="equal")
        count = f"  ({_accuracy(pred, gt, wrong)})" if panel and gt is not None else ""
        ax.set_title(names[panel] + count, fontsize=9)
        ax.set_xlabel("to the right of the sensor (m)", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0, 0].set_ylabel("ahead of the sensor (m)", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.1, 1, 0.95 if title else 1))
    _legend(fig, classes, [(wrong, WRONG), ("not scored", UNSCORED_BEV)])
    return save_figure(fig, path, dpi=110)


@dataclass
class Window:
    """What the agent did on frames A..B-1 of one sequence."""

    sequence: str
    frames: list[int] = field(default_factory=list)
    points: list = field(default_factory=list)        # (N, 4) per scan
    ground_truth: list = field(default_factory=list)  # (N,) or None per scan
    segmenter: list = field(default_factory=list)     # (N,) arg-max of the segmenter per scan
    fused: dict = field(default_factory=dict)         # fuser -> [(N,) per scan]
    segmenter_name: str = ""
    diagnostic: bool = False
    classes: Any = None
    view: Any = "kitti-tracking"


def draw_window(w: Window, out: str | os.PathLike[str], *, prefix: str = "") -> list[Path]:
    """Write ``<prefix>strip.png`` and ``<prefix>bev.png`` for a rendered window into ``out``."""
    out = Path(out)
    seg = w.segmenter_name + (" (diagnostic)" if w.diagnostic else "")
    fusers = [f for f in w.fused if f != "none"]
    rows = {f"segmenter\n{seg}": w.segmenter, **{f"fused\n{f}": w.fused[f] for f in fusers}}
    span = f"{w.frames[0]}-{w.frames[-1]}" if len(w.frames) > 1 else f"{w.frames[0]}"
    title = (f"sequence {w.sequence}, frames {span}: {seg}"
             + (f" + {', '.join(fusers)}" if fusers else "") + " (red = wrong)")
    strip = figure_strip(w.points, w.ground_truth, rows, out / f"{prefix}strip.png",
                         classes=w.classes, view=w.view, frames=w.frames, title=title)
    last = len(w.frames) - 1
    name = fusers[0] if fusers else None
    pred = w.fused[name][last] if name else w.segmenter[last]
    bev = figure_bev(w.points[last], w.ground_truth[last], pred, out / f"{prefix}bev.png", classes=w.classes,
                     title=f"sequence {w.sequence}, frame {w.frames[last]}: {seg}" + (f" + {name}" if name else ""))
    return [strip, bev]


__all__ = ["Window", "class_palette", "draw_window", "figure_bev", "figure_strip", "point_color_index",
           "range_image_rgb", "save_figure"]
