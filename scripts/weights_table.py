"""The sim-to-real comparison table of the model card, from evaluate's results.json files.

    python scripts/weights_table.py            # print the markdown table
    python scripts/weights_table.py --json docs/data/weights_table.json

Rows: (data, segmenter) pairs; columns: per fuser car / pedestrian / cyclist / background IoU and
the mean over the classes present. Every number is read from a ``results.json`` that
``dtsbench evaluate`` wrote under ``baselines/results/`` (the runs are listed in ``RUNS``, with
the command that makes each: ``scripts/sim_to_real_runs.sh`` runs them all).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RES = REPO / "baselines" / "results"
SHIPPED = "DBLiDARNet, shipped weights (sim-v2 + real pseudo-labels, since 2026-12-21)"
CORE = (SHIPPED, "DBLiDARNet, earlier shipped weights (sim-v2 only)", "projection baseline")
"""The rows of ``--core``: the model card's side-by-side table."""
RUNS = [
    # (data label, segmenter label, results folder)
    # the shipped weights since 2026-12-21: round 6's pick of the val-split rule (issue 16)
    ("sim-v2 test (4 x 100)", SHIPPED, "dblidarnet"),
    ("sim-v2 test2 (4 x 100, new streets)", SHIPPED, "sim-v2-test2_dblidarnet-r6"),
    ("sim-v2 test2 (4 x 100, new streets)", "projection baseline", "sim-v2-test2_projection"),
    ("sim-v4 test (4 x 100)", SHIPPED, "sim-v4_dblidarnet-default"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", SHIPPED, "real-sk_dblidarnet-default"),
    # until 2026-12-21 the shipped weights were these (sim-v2 only); its main-job results moved
    # to dblidarnet-sim-v2-only
    ("sim-v2 test (4 x 100)", "DBLiDARNet, earlier shipped weights (sim-v2 only)", "dblidarnet-sim-v2-only"),
    ("sim-v2 test (4 x 100)", "DBLiDARNet, candidate (sim-v4 + real pseudo-labels)", "sim-v2_dblidarnet-v4real"),
    ("sim-v2 test (4 x 100)", "DBLiDARNet, sim-v2 + sim-v4 + real pseudo-labels", "sim-v2_dblidarnet-mix"),
    ("sim-v2 test (4 x 100)", "projection baseline", "fusers_projection"),
    ("sim-v4 test (4 x 100)", "DBLiDARNet, earlier shipped weights (sim-v2 only)", "sim-v4_dblidarnet-v2"),
    ("sim-v4 test (4 x 100)", "DBLiDARNet, candidate (sim-v4 + real pseudo-labels)", "sim-v4_dblidarnet-v4real"),
    ("sim-v4 test (4 x 100)", "DBLiDARNet, sim-v2 + sim-v4 + real pseudo-labels", "sim-v4_dblidarnet-mix"),
    ("sim-v4 test (4 x 100)", "projection baseline", "sim-v4_projection"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "DBLiDARNet, earlier shipped weights (sim-v2 only)", "real-sk_dblidarnet-v2"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "DBLiDARNet, candidate (sim-v4 + real pseudo-labels)", "real-sk_dblidarnet-v4real"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "DBLiDARNet, sim-v2 + sim-v4 + real pseudo-labels", "real-sk_dblidarnet-mix"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "projection baseline", "real-sk_projection"),
    # the newest candidate: mix3 below fine-tuned 1,800 more steps on sim-v2 + real pseudo-labels
    # (share 0.2) with --real-masks 0.7, chosen by sim-v2 validation + held-out real agreement;
    # evaluated as /work/runs/p1/final-best.pt, byte-identical to
    # baselines/weights/candidates/dblidarnet-sim-v2-real-masks.pt (sha256 627f68ca...)
    ("sim-v2 test (4 x 100)", "DBLiDARNet, new candidate (sim-v2 + real pseudo-labels + real masks)", "sim-v2_dblidarnet-v2real"),
    ("sim-v4 test (4 x 100)", "DBLiDARNet, new candidate (sim-v2 + real pseudo-labels + real masks)", "sim-v4_dblidarnet-v2real"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "DBLiDARNet, new candidate (sim-v2 + real pseudo-labels + real masks)", "real-sk_dblidarnet-v2real"),
    # the new candidate with per-class logit offsets fitted on the 120 sim-v2 validation frames
    # (scripts/calibrate_offsets.py, docs/data/calibration_v2real.json); evaluated as
    # /work/runs/cal/v2real-cal.pt, byte-identical to
    # baselines/weights/candidates/dblidarnet-sim-v2-real-masks-cal.pt (sha256 1a7ba23c...); no fuser only
    ("sim-v2 test (4 x 100)", "DBLiDARNet, new candidate, calibrated offsets", "sim-v2_dblidarnet-v2real-cal"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "DBLiDARNet, new candidate, calibrated offsets", "real-sk_dblidarnet-v2real-cal"),
    # experiments of 2026-12-18, none kept in the repo (each is rebuilt from committed files in
    # minutes, except the fine-tuning): the shipped weights and the new candidate blended in
    # weight space (scripts/interpolate_weights.py --alpha 0.8 / 0.9, alpha = the candidate's
    # share), then calibrated like it; and the new candidate fine-tuned 1,400 more steps (seed 41,
    # real share 0.2, lr 3e-5, --weight-ema 0.996 from step 600; best point step 1000), calibrated.
    # Evaluated as /work/runs/{w8,w9,a}/cal.pt; sha256 in the closing note of 2026-12-18.
    ("sim-v2 test (4 x 100)", "experiment: shipped + candidate at alpha 0.8, calibrated", "sim-v2_dblidarnet-wise08-cal"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "experiment: shipped + candidate at alpha 0.8, calibrated", "real-sk_dblidarnet-wise08-cal"),
    ("sim-v2 test (4 x 100)", "experiment: shipped + candidate at alpha 0.9, calibrated", "sim-v2_dblidarnet-wise09-cal"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "experiment: shipped + candidate at alpha 0.9, calibrated", "real-sk_dblidarnet-wise09-cal"),
    ("sim-v2 test (4 x 100)", "experiment: candidate + 1,400 steps with weight EMA, calibrated", "sim-v2_dblidarnet-ft1400-cal"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "experiment: candidate + 1,400 steps with weight EMA, calibrated", "real-sk_dblidarnet-ft1400-cal"),
    # 2026-12-18, second session: the rule declared before scoring (docs/training.md, "A
    # validation split of its own") picked this blend, alpha 0.9, calibrated on the sim-v2 val
    # split; evaluated as baselines/weights/candidates/dblidarnet-sim-v2-real-blend09-valcal.pt
    # (sha256 98aab21b...), not kept in the repo (rebuilt with scripts/interpolate_weights.py
    # --alpha 0.9 and scripts/calibrate_offsets.py)
    ("sim-v2 test (4 x 100)", "experiment: shipped + candidate at alpha 0.9, calibrated on the sim-v2 val split", "sim-v2_dblidarnet-wise09-valcal"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "experiment: shipped + candidate at alpha 0.9, calibrated on the sim-v2 val split", "real-sk_dblidarnet-wise09-valcal"),
    ("sim-v2 test (4 x 100)", "experiment: alpha-0.8 blend + 900 steps (real share 0.3, EMA), calibrated on the sim-v2 val split", "sim-v2_dblidarnet-ft08-valcal"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "experiment: alpha-0.8 blend + 900 steps (real share 0.3, EMA), calibrated on the sim-v2 val split", "real-sk_dblidarnet-ft08-valcal"),
    ("sim-v2 test (4 x 100)", "experiment: the same, calibrated on the val split reweighted to the training class mix", "sim-v2_dblidarnet-mixcal"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "experiment: the same, calibrated on the val split reweighted to the training class mix", "real-sk_dblidarnet-mixcal"),
    # round 4 of the rule (declared 2026-12-18 19:15 UTC): run d's network fine-tuned 600 more steps
    # (lr 1e-5, real share 0.15, EMA; step 150), calibrated as round 3; kept as
    # baselines/weights/candidates/dblidarnet-sim-v2-real-ft08-r4.pt. test2: sim-v2's second test set
    # (new streets, added 2026-12-18), scored for the shipped weights and rounds 3 and 4's picks only
    ("sim-v2 test (4 x 100)", "experiment: round 4's pick (the same network + 600 steps, real share 0.15), calibrated as round 3", "sim-v2_dblidarnet-r4"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "experiment: round 4's pick (the same network + 600 steps, real share 0.15), calibrated as round 3", "real-sk_dblidarnet-r4"),
    ("sim-v2 test2 (4 x 100, new streets)", "DBLiDARNet, earlier shipped weights (sim-v2 only)", "sim-v2-test2_dblidarnet"),
    ("sim-v2 test2 (4 x 100, new streets)", "experiment: round 3's pick (the 900-step run, calibrated on the reweighted val split)", "sim-v2-test2_dblidarnet-mixcal"),
    ("sim-v2 test2 (4 x 100, new streets)", "experiment: round 4's pick (the same network + 600 steps, real share 0.15), calibrated as round 3", "sim-v2-test2_dblidarnet-r4"),
    # the same weights on the real frames in the earlier full-turn mode: one pass over a 360-degree
    # panorama, where a front-view network sees coordinates it never saw in training
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "DBLiDARNet, earlier shipped weights (sim-v2 only), coverage=panorama", "real-sk_dblidarnet-v2-panorama"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "DBLiDARNet, sim-v2 + sim-v4 + real pseudo-labels, coverage=panorama", "real-sk_dblidarnet-mix-panorama"),
    # two fine-tunings of the sim-v2 + sim-v4 + pseudo-label candidate, 2,400 more steps each (lr
    # 5e-5, real share 0.3, seed 17), the same but for --real-masks 0.7; their weights were not
    # kept (sha256 1babf39a... and ca12a4a0...; /work/runs/mix2 and mix3 of 2026-12-17); mix3 is now
    # kept as baselines/weights/candidates/dblidarnet-sim-v2v4-real-masks.pt, the new candidate's parent
    ("sim-v2 test (4 x 100)", "experiment: candidate + 2,400 steps", "sim-v2_dblidarnet-mix2"),
    ("sim-v2 test (4 x 100)", "experiment: candidate + 2,400 steps with --real-masks 0.7", "sim-v2_dblidarnet-mix3"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "experiment: candidate + 2,400 steps", "real-sk_dblidarnet-mix2"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "experiment: candidate + 2,400 steps with --real-masks 0.7", "real-sk_dblidarnet-mix3"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "DBLiDARNet, earlier shipped weights, adapt=bn (prior 4)", "real-sk_dblidarnet-v2-adaptbn-p4"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "DBLiDARNet, sim-v2 + sim-v4 + real pseudo-labels, adapt=bn (prior 0)", "real-sk_dblidarnet-mix-adaptbn-p0"),
    ("real SemanticKITTI 00, 3 labelled of 10 scans", "DBLiDARNet, sim-v2 + sim-v4 + real pseudo-labels, adapt=bn (prior 4)", "real-sk_dblidarnet-mix-adaptbn-p4"),
]
FUSERS = ("none", "bayes")
CLASSES = ("car", "pedestrian", "cyclist", "background")


def pct(v) -> str:
    return "-" if v is None else f"{100 * v:.1f}"


def rows(core: bool = False) -> list[dict]:
    out = []
    order = {d: i for i, d in enumerate(dict.fromkeys(d for d, _, _ in RUNS))}
    runs = sorted((r for r in RUNS if r[1] in CORE), key=lambda r: (order[r[0]], CORE.index(r[1]))) if core else RUNS
    for data, seg, folder in runs:
        path = RES / folder / "results.json"
        if not path.exists():
            out.append({"data": data, "segmenter": seg, "results": str(path.relative_to(REPO)), "missing": True})
            continue
        rec = json.loads(path.read_text())
        totals = {t["fuser"]: t for t in rec["totals"]}
        entry = {"data": data, "segmenter": seg, "results": str(path.relative_to(REPO)),
                 "command": rec.get("command"), "finished": rec.get("finished"), "fusers": {}}
        for f in FUSERS:
            t = totals.get(f)
            if t is not None:
                entry["fusers"][f] = {"iou": t["iou"], "miou": t["miou"], "scored_scans": t["scored_scans"]}
        out.append(entry)
    return out


def markdown(table: list[dict]) -> str:
    head = "| data | segmenter | fuser | car | pedestrian | cyclist | background | mIoU |"
    lines = [head, "|---|---|---|---:|---:|---:|---:|---:|"]
    for e in table:
        if e.get("missing"):
            lines.append(f"| {e['data']} | {e['segmenter']} | (not run: {e['results']}) | | | | | |")
            continue
        for f, v in e["fusers"].items():
            iou = v["iou"]
            lines.append(f"| {e['data']} | {e['segmenter']} | {f} | " + " | ".join(pct(iou.get(c)) for c in CLASSES)
                         + f" | {pct(v['miou'])} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--core", action="store_true", help="only the shipped weights, the earlier ones and the "
                    "projection baseline, grouped by data")
    args = ap.parse_args(argv)
    table = rows(core=args.core)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(table, indent=1))
    print(markdown(table))
    return 0


if __name__ == "__main__":
    sys.exit(main())
