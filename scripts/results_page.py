"""Markdown tables of a recorded ``dtsbench evaluate`` run, for the pages in baselines/results/.

    python scripts/results_page.py baselines/results/dblidarnet/results.json [--base none]

Prints: the totals per fuser (class IoU, mIoU, background, gain over the base fuser, median fuse
ms), each sequence's base -> fuser change per class for every other fuser, and the temporal
consistency totals (flip rate, VC_5). Everything is read from the file; the prose around the
tables is written by hand.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dtsbench.outputs.tables import change_by_sequence, pct


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", type=Path)
    ap.add_argument("--base", default="none", help="the fuser the gains are measured against")
    args = ap.parse_args(argv)
    try:
        d = json.loads(args.results.read_text())
        totals = [t for t in d["totals"] if t["sequence"] == "total"]
        records = d["records"]
    except (OSError, ValueError, KeyError) as exc:
        print(f"results_page: {args.results}: not a dtsbench results.json ({exc})", file=sys.stderr)
        return 2
    scored = totals[0]["scored_classes"]
    base = next((t for t in totals if t["fuser"] == args.base), totals[0])
    print(f"Command: `{d.get('command', '?')}`\n")
    print("| fuser | " + " | ".join(scored) + " | mIoU | background | gain vs " + base["fuser"]
          + " (mIoU) | fuse ms (median) |")
    print("|---" * (len(scored) + 5) + "|")
    for t in totals:
        print(f"| {t['fuser']} | " + " | ".join(pct(t["iou"].get(c)) for c in scored)
              + f" | {pct(t['miou'])} | {pct(t['iou'].get('background'))} | "
              f"{100 * (t['miou'] - base['miou']):+.1f} | {t['timings_ms']['fuse']:.1f} |")
    for t in totals:
        if t["fuser"] == base["fuser"]:
            continue
        print(f"\n{base['fuser']} -> {t['fuser']} per sequence (IoU %, change):\n")
        print("\n".join(change_by_sequence(records, scored, base["fuser"], t["fuser"])))
    if all("consistency" in t for t in totals):
        print("\nTemporal consistency (totals, %):\n")
        print("| fuser | flip rate (lower is steadier) | VC_5 (higher is steadier) |")
        print("|---|---|---|")
        for t in totals:
            c = t["consistency"]
            print(f"| {t['fuser']} | {pct(c.get('flip_rate'))} | {pct(c.get('vc5'))} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
