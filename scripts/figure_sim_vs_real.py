"""Bird's-eye view of one simulated scan beside one real KITTI scan, both coloured by class.

    python scripts/figure_sim_vs_real.py [--out docs/figures/sim_vs_real.png] [--seed 0] [--frame 20]

Left: a scan of the simulator (sequence seed ``--seed``, frame ``--frame``), exact labels.
Right: SemanticKITTI sequence 00 scan 000000 from ../shared/data, its labels reduced to the
paper's classes (car / pedestrian / cyclist, the rest background). Same axes and scale; the
camera's field of view (where KITTI tracking labels objects) is drawn on both. Below each, the
histogram of ranges and the points-per-scan count.
"""
from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"


def _bev(ax, xyz, labels, title, extent):
    from dtsbench.labels import OBJECTS

    colors = OBJECTS.color_array()
    lab = np.where(labels < 0, 0, labels)
    # Background by height (darker low), objects in their class colours, drawn on top.
    bg = lab == 0
    z = np.clip((xyz[bg, 2] + 2.0) / 5.0, 0, 1)
    ax.scatter(xyz[bg, 0], xyz[bg, 1], s=0.15, c=np.stack([0.35 + 0.5 * z] * 3, 1), linewidths=0, rasterized=True)
    for k in (1, 2, 3):
        m = lab == k
        ax.scatter(xyz[m, 0], xyz[m, 1], s=0.6, color=colors[k], linewidths=0, rasterized=True,
                   label=f"{OBJECTS.names[k]} ({int(m.sum()):,})")
    a = np.deg2rad(40.5)
    r = extent
    ax.plot([r * np.cos(a), 0, r * np.cos(a)], [r * np.sin(a), 0, -r * np.sin(a)], "k--", lw=0.6)
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, forward)")
    ax.set_ylabel("y (m, left)")
    ax.set_title(f"{title}\n{len(xyz):,} points", fontsize=10)
    ax.legend(loc="lower left", fontsize=7, markerscale=8, frameon=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "figures" / "sim_vs_real.png")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frame", type=int, default=20)
    ap.add_argument("--extent", type=float, default=45.0, help="half width of the square view (m)")
    args = ap.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import dtsbench
    from dtsbench.sim.writer import SequenceSimulator, sequence_seed

    sim = SequenceSimulator(sequence_seed(args.seed, 0), frames=args.frame + 1)
    fr = sim.frame(args.frame)
    sim_xyz, sim_lab = fr.points[:, :3], fr.classes

    real_root = DATA / "semantickitti"
    if not real_root.is_dir():
        raise SystemExit(f"{real_root}: not found (the real KITTI scan for the right panel)")
    real = dtsbench.open_dataset(real_root, classes="objects").sequence("00").frame(0)
    real_xyz, real_lab = real.scan.points[:, :3], real.labels

    fig = plt.figure(figsize=(12, 8.2))
    gs = fig.add_gridspec(2, 2, height_ratios=[4, 1], hspace=0.3)
    ax0, ax1 = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[0, 1])
    _bev(ax0, sim_xyz, sim_lab, f"simulated (dtsbench sim, seed {args.seed}, frame {args.frame})", args.extent)
    _bev(ax1, real_xyz, real_lab, "real (SemanticKITTI 00/000000, labels reduced)", args.extent)
    ax1.sharey(ax0)
    for col, (xyz, pts, name) in enumerate(((sim_xyz, fr.points, "simulated"), (real_xyz, real.scan.points, "real"))):
        ax = fig.add_subplot(gs[1, col])
        r = np.linalg.norm(xyz, axis=1)
        ax.hist(r, bins=np.arange(0, 122, 2), color="0.4")
        ax.set_yscale("log")
        ax.set_xlabel("range (m)")
        ax.set_ylabel("points")
        ax.set_title(f"{name}: ranges; mean intensity {pts[:, 3].mean():.2f}", fontsize=9)
    fig.suptitle("Bird's-eye view, same scale: simulated HDL-64E scan vs a real KITTI scan", fontsize=12)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".png", dir=args.out.parent)
    os.close(fd)
    fig.savefig(tmp, dpi=90)
    os.chmod(tmp, 0o644)
    os.replace(tmp, args.out)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e3:.0f} KB)")


if __name__ == "__main__":
    main()
