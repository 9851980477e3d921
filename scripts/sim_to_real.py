"""Measure the sim-to-real gap of DBLiDARNet: input distributions, row fill, confusion, ablations.

    python scripts/sim_to_real.py [--weights A.pt --weights B.pt ...] [--sim PATH]

Writes ``docs/data/sim_to_real.json`` (with date, machine, load and versions), the figures
``docs/figures/sim_to_real_channels.png`` and ``docs/figures/sim_to_real_rows.png``, and the page
``docs/sim-to-real.md`` from that JSON. Real data: every scan in ../shared/data/semantickitti (10,
3 labelled) and ../shared/data/kitti-raw-2011_09_26-unlabelled (5); simulated: the first 10 scans
of each sequence of the embedded benchmark's TRAIN split (never its test split). Confusion and the
channel ablation use the labelled real frames only (objects class set, points in the camera's
field of view, as the benchmark scores them).
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
CHANNELS = ("x", "y", "z", "intensity", "range")
BINS = {"x": np.linspace(0, 80, 81), "y": np.linspace(-40, 40, 81), "z": np.linspace(-3, 3, 61),
        "intensity": np.linspace(0, 1, 51), "range": np.linspace(0, 80, 81)}
ABLATIONS = {
    "as is": lambda p, m: p,
    "intensity = training mean": lambda p, m: _with(p, 3, np.full(len(p), m[3], np.float32)),
    "intensity x 0.5": lambda p, m: _with(p, 3, p[:, 3] * 0.5),
    "intensity x 1.5 (clipped)": lambda p, m: _with(p, 3, np.minimum(p[:, 3] * 1.5, 1.0)),
    "z + 0.2 m": lambda p, m: _with(p, 2, p[:, 2] + 0.2),
    "z - 0.2 m": lambda p, m: _with(p, 2, p[:, 2] - 0.2),
}


def _with(points: np.ndarray, col: int, values: np.ndarray) -> np.ndarray:
    out = points.copy()
    out[:, col] = values
    return out


def machine() -> dict:
    """dtsbench.runtime.machine.machine(), with the date and the versions that made the figures."""
    import torch

    from dtsbench.runtime.machine import machine as this_machine

    return {"date": datetime.datetime.now().isoformat(timespec="seconds"), **this_machine(),
            "python": platform.python_version(), "numpy": np.__version__, "torch": torch.__version__}


def frames(path: Path, limit_per_seq: int | None = None):
    from dtsbench import open_dataset

    ds = open_dataset(path, classes="objects")
    for s in ds.sequences:
        seq = ds.sequence(s)
        n = len(seq) if limit_per_seq is None else min(len(seq), limit_per_seq)
        for i in range(n):
            yield seq.frame(i)


def image_stats(frames_, view) -> tuple[dict, np.ndarray, int]:
    """Per-channel histograms over filled pixels, per-row fill rate, frame count."""
    from dtsbench.projection import project

    hist = {c: np.zeros(len(BINS[c]) - 1) for c in CHANNELS}
    fill = np.zeros(view.height)
    n = 0
    for fr in frames_:
        pr = project(fr.scan.points, view)
        vals = pr.image[pr.mask]
        for k, c in enumerate(CHANNELS):
            hist[c] += np.histogram(vals[:, k], BINS[c])[0]
        fill += pr.mask.mean(axis=1)
        n += 1
    return {c: (h / max(h.sum(), 1)).tolist() for c, h in hist.items()}, fill / max(n, 1), n


def confusion(seg, labelled, transform, mean) -> np.ndarray:
    from dtsbench.scan import Scan
    from dtsbench.metrics.confusion import ConfusionMatrix

    cm = ConfusionMatrix(4)
    for fr in labelled:
        sc = fr.scan
        pts = transform(sc.points, mean).astype(np.float32)
        probs = seg.predict(Scan(points=pts, pose=sc.pose, sequence=sc.sequence, frame=sc.frame))
        pred = probs.argmax(1)
        cm.update(fr.labels, pred)
    return cm.matrix


def iou(conf: np.ndarray) -> list:
    from dtsbench.metrics.confusion import ConfusionMatrix

    return [None if np.isnan(v) else round(float(100 * v), 1) for v in ConfusionMatrix(4, conf).compute()]


def view_deg(rec: dict) -> str:
    from dtsbench.projection import get_view

    return f"{get_view(rec['view']).hfov_deg:g}"


def write_page(rec: dict, out: Path) -> None:
    from dtsbench.runtime.machine import describe_machine

    names = ["background", "car", "pedestrian", "cyclist"]
    m = rec["machine"]
    lines = [
        "# The sim-to-real gap",
        "",
        f"*Written by `python scripts/sim_to_real.py` from `docs/data/sim_to_real.json` "
        f"({m['date']}, {describe_machine(m)}).*",
        "",
        f"Real: {rec['real_frames']} scans from `../shared/data` (SemanticKITTI 00 and KITTI raw); "
        f"simulated: {rec['sim_frames']} scans of `{rec['sim']}`. Range images in the "
        f"`{rec['view']}` view.",
        "",
        "![input distributions](figures/sim_to_real_channels.png)",
        "",
        "![row fill](figures/sim_to_real_rows.png)",
        "",
        f"Filled pixels: real {100 * rec['fill']['real']:.1f} %, simulated {100 * rec['fill']['sim']:.1f} %.",
        "",
        "SemanticKITTI scores every point of the turn; the share of each class's labelled points "
        f"that a {view_deg(rec)}-degree front view sees: "
        + ", ".join(f"{k} {'-' if v is None else f'{100 * v:.1f} %'}" for k, v in rec.get("in_front_view", {}).items())
        + ". The network therefore labels the whole turn there (`coverage=full`, the default for such "
        "data): it runs on its own front view of the scan turned to 8 directions 45 degrees apart, "
        "so that every part of the turn reaches it in the coordinates of a front view, the only ones "
        "it was trained on.",
        "",
        "Below, each checkpoint on the labelled real frames, run on the whole turn unless the row says otherwise.",
        "",
    ]
    for w in rec["weights"]:
        lines += [f"## `{w['name']}`", "",
                  f"Confusion on the {rec['labelled_frames']} labelled real frames (points, rows = "
                  "ground truth, columns = prediction):", "",
                  "| truth \\ predicted | " + " | ".join(names) + " |",
                  "|---|" + "---:|" * 4]
        for r, row in zip(names, w["confusion"]):
            lines.append(f"| {r} | " + " | ".join(f"{v:,}" for v in row) + " |")
        lines += ["", "Channel ablation (point IoU %, same frames):", "",
                  "| input | " + " | ".join(names) + " |", "|---|" + "---:|" * 4]
        for a, vals in w["ablation"].items():
            lines.append(f"| {a} | " + " | ".join("-" if v is None else f"{v:.1f}" for v in vals) + " |")
        lines.append("")
    out.write_text("\n".join(lines))


def main(argv=None) -> int:
    from dtsbench.projection import get_view
    from dtsbench.segmenters.dblidarnet.segmenter import DBLiDARNetSegmenter, shipped_weights_path

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", action="append", type=Path, help="checkpoints to compare (default: shipped)")
    ap.add_argument("--sim", type=Path, default=None, help="simulated KITTI-tracking root "
                    "(default: the embedded benchmark's train split)")
    ap.add_argument("--sim-frames", type=int, default=10, help="scans per simulated sequence")
    ap.add_argument("--json", type=Path, default=ROOT / "docs" / "data" / "sim_to_real.json")
    ap.add_argument("--page-only", action="store_true",
                    help="rewrite docs/sim-to-real.md from --json without measuring anything")
    args = ap.parse_args(argv)
    if args.page_only:
        write_page(json.loads(args.json.read_text()), ROOT / "docs" / "sim-to-real.md")
        print("wrote docs/sim-to-real.md")
        return 0

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if args.sim is None:
        from dtsbench.sim.benchmark import benchmark_path

        args.sim = benchmark_path("sim-v2", split="train")
    weights = args.weights or [shipped_weights_path()]
    view = get_view("kitti-tracking")
    real_paths = [SHARED / "semantickitti", SHARED / "kitti-raw-2011_09_26-unlabelled"]
    real_frames = [fr for p in real_paths for fr in frames(p)]
    labelled = [fr for fr in real_frames if fr.labels is not None]
    real_hist, real_fill, n_real = image_stats(real_frames, view)
    sim_hist, sim_fill, n_sim = image_stats(frames(args.sim, args.sim_frames), view)

    rec = {"machine": machine(), "view": view.name, "sim": str(args.sim), "sim_frames": n_sim,
           "real_frames": n_real, "labelled_frames": len(labelled), "bins": {c: BINS[c].tolist() for c in CHANNELS},
           "hist": {"real": real_hist, "sim": sim_hist},
           "row_fill": {"real": real_fill.tolist(), "sim": sim_fill.tolist()},
           "fill": {"real": float(real_fill.mean()), "sim": float(sim_fill.mean())}, "weights": []}
    from dtsbench.projection import project

    # SemanticKITTI scores every point: how much of each class a 90-degree front view sees
    lab = np.concatenate([fr.labels for fr in labelled])
    inv = np.concatenate([project(fr.scan.points, view).in_view for fr in labelled])
    rec["in_front_view"] = {n: (None if not (lab == c).any() else round(float(inv[lab == c].mean()), 3))
                            for c, n in enumerate(["background", "car", "pedestrian", "cyclist"])}
    for w in weights:
        seg = DBLiDARNetSegmenter(weights=w, coverage="full")
        mean = seg._mean
        entry = {"name": w.name, "path": str(w), "ablation": {}}
        for name, fn in ABLATIONS.items():
            conf = confusion(seg, labelled, fn, mean)
            if name == "as is":
                entry["confusion"] = conf.tolist()
            entry["ablation"][name] = iou(conf)
            print(f"{w.name}: {name}: IoU {entry['ablation'][name]}", file=sys.stderr)
        seg.coverage = "view"
        entry["ablation"]["front view only (coverage=view)"] = iou(confusion(seg, labelled, ABLATIONS["as is"], mean))
        rec["weights"].append(entry)

    args.json.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.json.with_suffix(".tmp")
    tmp.write_text(json.dumps(rec, indent=1))
    os.replace(tmp, args.json)

    figs = ROOT / "docs" / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 5, figsize=(16, 3.2))
    for ax, c in zip(axes, CHANNELS):
        b = np.asarray(rec["bins"][c])
        mid = (b[1:] + b[:-1]) / 2
        ax.plot(mid, rec["hist"]["sim"][c], label=f"simulated ({n_sim} scans)")
        ax.plot(mid, rec["hist"]["real"][c], label=f"real KITTI ({n_real} scans)")
        ax.set_xlabel(c + (" (m)" if c != "intensity" else ""))
        ax.set_ylabel("share of filled pixels")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Range-image inputs, {view.name} view ({view.height}x{view.width})")
    fig.tight_layout()
    fig.savefig(figs / "sim_to_real_channels.png", dpi=100)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.plot(np.arange(view.height), 100 * np.asarray(rec["row_fill"]["sim"]), label="simulated")
    ax.plot(np.arange(view.height), 100 * np.asarray(rec["row_fill"]["real"]), label="real KITTI")
    ax.set_xlabel("range-image row (0 = top, +3 deg)")
    ax.set_ylabel("filled pixels (%)")
    ax.set_ylim(0, 105)
    ax.legend()
    fig.tight_layout()
    fig.savefig(figs / "sim_to_real_rows.png", dpi=100)
    plt.close(fig)
    write_page(rec, ROOT / "docs" / "sim-to-real.md")
    print(f"wrote {args.json}, docs/sim-to-real.md and two figures")
    return 0


if __name__ == "__main__":
    sys.exit(main())
