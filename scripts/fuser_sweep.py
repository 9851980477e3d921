"""Compare the built-in fusers and the Bayes filter's prior / gate / clamp / motion choices.

Every configuration runs on the SAME segmenter outputs (one ``dtsbench.evaluate`` call with the
fusers given as a mapping name -> object), on the embedded benchmark's test split. Writes
``results.json`` / ``results.csv`` (the evaluate command's format) into --out and a markdown
table (totals per configuration, per-sequence gains of ``bayes`` over ``none``) to --md.

    python scripts/fuser_sweep.py --segmenter projection --max-frames 100 \
        --out baselines/results/fusers_projection --md baselines/results/fusers_projection.md
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from dtsbench.fusers.bayes import BayesFuser
from dtsbench.fusers.ema import EMAFuser
from dtsbench.fusers.none import NoFuser
from dtsbench.fusers.vote import MajorityVoteFuser
from dtsbench.sim.benchmark import DEFAULT_BENCHMARK

CONFIGS = {
    "none": lambda: NoFuser(),
    # the paper's filter as written: unbounded log odds, ego-motion association
    "bayes paper (clamp=none eps=1e-4 ego)": lambda: BayesFuser(clamp="none", eps=1e-4, motion="ego"),
    "bayes clamp=10 eps=1e-4 ego": lambda: BayesFuser(clamp=10, eps=1e-4, motion="ego"),
    "bayes clamp=3 eps=0.05 ego": lambda: BayesFuser(clamp=3, eps=0.05, motion="ego"),
    "bayes clamp=3 eps=0.05 ego gate=0.25": lambda: BayesFuser(clamp=3, eps=0.05, motion="ego", gate=0.25),
    "bayes clamp=3 eps=0.05 ego prior=0.5": lambda: BayesFuser(clamp=3, eps=0.05, motion="ego", prior=0.5),
    "bayes clamp=3 eps=0.05 ego kdtree": lambda: BayesFuser(clamp=3, eps=0.05, motion="ego", method="kdtree"),
    "bayes clamp=3 eps=0.05 object": lambda: BayesFuser(clamp=3, eps=0.05, motion="object"),
    "bayes clamp=3 eps=1e-4 object": lambda: BayesFuser(clamp=3, eps=1e-4, motion="object"),
    "bayes clamp=10 eps=1e-4 object": lambda: BayesFuser(clamp=10, eps=1e-4, motion="object"),
    "bayes clamp=5 eps=0.05 object": lambda: BayesFuser(clamp=5, eps=0.05, motion="object"),
    "bayes clamp=7 eps=0.05 object": lambda: BayesFuser(clamp=7, eps=0.05, motion="object"),
    "bayes clamp=10 eps=0.05 object": lambda: BayesFuser(clamp=10, eps=0.05, motion="object"),
    "bayes clamp=1 eps=0.05 object": lambda: BayesFuser(clamp=1, eps=0.05, motion="object"),
    "bayes clamp=3 eps=0.05 object gate=0.25": lambda: BayesFuser(clamp=3, eps=0.05, motion="object", gate=0.25),
    "bayes clamp=3 eps=0.05 object gate=1.0": lambda: BayesFuser(clamp=3, eps=0.05, motion="object", gate=1.0),
    "vote k=5 ego": lambda: MajorityVoteFuser(k=5, motion="ego"),
    "vote k=5 object": lambda: MajorityVoteFuser(k=5, motion="object"),
    "ema alpha=0.5 ego": lambda: EMAFuser(alpha=0.5, motion="ego"),
    "ema alpha=0.5 object": lambda: EMAFuser(alpha=0.5, motion="object"),
}


def _fmt(v):
    return "-" if v is None else f"{100 * v:.1f}"


def markdown(records, classes, title, compare="bayes") -> str:
    scored = [c for c in classes if c != "background"]
    totals = [r for r in records if r["sequence"] == "total"]
    base = {r["sequence"]: r for r in records if r["fuser"] == "none"}
    lines = [f"# {title}", "", "## Totals (IoU %, intersections and unions summed over every scan)", "",
             "| fuser | " + " | ".join(scored) + " | mIoU | background | gain vs none (mIoU) | fuse ms (median) |",
             "|---|" + "---|" * (len(scored) + 4)]
    for r in totals:
        gain = None if r["miou"] is None or base["total"]["miou"] is None else r["miou"] - base["total"]["miou"]
        ms = r.get("timings_ms", {}).get("fuse")
        lines.append(f"| {r['fuser']} | " + " | ".join(_fmt(r["iou"].get(c)) for c in scored)
                     + f" | {_fmt(r['miou'])} | {_fmt(r['iou'].get('background'))} | "
                     + ("-" if gain is None else f"{100 * gain:+.1f}") + " | "
                     + ("-" if ms is None else f"{ms:.1f}") + " |")
    lines += ["", f"## Per sequence: none -> {compare} (IoU %, gain)", "",
              "| sequence | " + " | ".join(scored) + " |", "|---|" + "---|" * len(scored)]
    for r in records:
        if r["fuser"] != compare or r["sequence"] == "total":
            continue
        b = base[r["sequence"]]
        cells = []
        for c in scored:
            x, y = b["iou"].get(c), r["iou"].get(c)
            cells.append("-" if x is None or y is None else f"{100 * x:.1f} -> {100 * y:.1f} ({100 * (y - x):+.1f})")
        lines.append(f"| {r['sequence']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--segmenter", default="projection")
    ap.add_argument("--weights", default=None)
    ap.add_argument("--benchmark", default=DEFAULT_BENCHMARK)
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--sequences", default=None)
    ap.add_argument("--configs", default=None, help="comma-separated subset of: " + ", ".join(CONFIGS))
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--md", type=Path, default=None)
    ap.add_argument("--compare", default="bayes clamp=3 eps=0.05 object",
                    help="the configuration whose per-sequence gains over none the markdown lists")
    args = ap.parse_args(argv)
    from dtsbench.evaluation.evaluate import evaluate

    names = list(CONFIGS) if not args.configs else [c.strip() for c in args.configs.split(",")]
    fusers = {n: CONFIGS[n]() for n in names}
    records = evaluate(benchmark=args.benchmark, segmenter=args.segmenter, fusers=fusers, weights=args.weights,
                       max_frames=args.max_frames, out=args.out, progress=False,
                       sequences=None if not args.sequences else args.sequences.split(","),
                       command=" ".join([Path(sys.argv[0]).name, *(argv or sys.argv[1:])]))
    if args.md:
        classes = list(records[0]["iou"])
        frames = f"first {args.max_frames} scans of each" if args.max_frames else "every scan of each"
        title = (f"Fusers on {args.benchmark} test ({frames} sequence), segmenter {args.segmenter}")
        tmp = args.md.with_suffix(".md.tmp")
        tmp.write_text(markdown(records, classes, title, args.compare))
        os.replace(tmp, args.md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
