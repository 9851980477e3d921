"""Rewrite the measured numbers of README.md and docs/*.md from the JSON files commands wrote.

    python scripts/docs_numbers.py            # rewrite every block in place
    python scripts/docs_numbers.py --check    # exit 1 (naming them) if a committed block is stale

A block is the text between ``<!-- numbers:NAME -->`` and ``<!-- /numbers:NAME -->`` (each on a
line of its own); NAME picks one of the generators in ``BLOCKS``. Nothing between the markers is
typed by hand: every table is computed from a recorded run and stamped with the file, the command
that wrote it, its date and the versions the file records (machine and load too where the file
has them). To change a number, rerun the command named in the stamp, then this script
(``bash scripts/make_docs.sh`` does both for the docs).

Pages: README.md, docs/**/*.md and the model cards baselines/weights/MODEL_CARD*.md.

Sources (all committed):

- ``baselines/results/*/results.json``: what ``dtsbench evaluate --out DIR`` wrote;
- ``docs/data/consistency_results.json``: the run ``scripts/make_figures.sh`` drew consistency.png from;
- ``docs/data/first_run.json``: ``python scripts/bench_first_run.py`` (the main job on a fresh machine);
- ``docs/data/scaling.json``, ``docs/data/contention.json``: ``bash scripts/measure_scaling.sh``;
- ``docs/data/replay_speed*.json``: ``scripts/bench_contention.py --plans serial --threads 1`` of a predictions replay;
- ``docs/bench_rosbag.json`` and ``docs/data/sim_to_real.json``: studies whose scripts were removed
  after them (``git show 7c770ea:scripts/NAME.py`` has each); their blocks say so.

To point the headline table at new runs (new weights, more real data), edit ``HEADLINE`` below.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from datetime import datetime
from pathlib import Path

from dtsbench.runtime.machine import describe_machine
from dtsbench.outputs.tables import change_by_sequence, pct

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "baselines" / "results"

# (data label, results folder under baselines/results[, segmenter label]): the README's headline
# table (the shipped weights and the projection baseline), in order.
SIM_V2 = "sim-v2 test, 4 x 100 scans (simulated)"
SIM_V2_TEST2 = "sim-v2 test2, 4 x 100 scans (simulated, new streets)"
SIM_V4 = "sim-v4 test, 4 x 100 scans (simulated, KITTI's measured sensor, street clutter)"
REAL = "SemanticKITTI 00, 10 scans, 3 labelled (real)"
HEADLINE = [
    (SIM_V2, "dblidarnet"),
    (SIM_V2, "fusers_projection"),
    (SIM_V4, "sim-v4_dblidarnet-default"),
    (SIM_V4, "sim-v4_projection"),
    (REAL, "real-sk_dblidarnet-default"),
    (REAL, "real-sk_projection"),
]
# The simulator-only weights on the same data (their model card, MODEL_CARD-sim-v2-only.md).
SIM_ONLY = "DBLiDARNet (simulator-only weights)"
EARLIER = [
    (SIM_V2, "dblidarnet-sim-v2-only", SIM_ONLY),
    (SIM_V2_TEST2, "sim-v2-test2_dblidarnet", SIM_ONLY),
    (SIM_V4, "sim-v4_dblidarnet-v2", SIM_ONLY),
    (REAL, "real-sk_dblidarnet-v2", SIM_ONLY),
]
# The shipped weights' model card: shipped, simulator-only and baseline side by side on every data set.
SHIPPED = "DBLiDARNet (shipped weights)"
WEIGHTS_TABLE = [
    (SIM_V2, "dblidarnet", SHIPPED), (SIM_V2, "dblidarnet-sim-v2-only", SIM_ONLY), (SIM_V2, "fusers_projection"),
    (SIM_V2_TEST2, "sim-v2-test2_dblidarnet-r6", SHIPPED), (SIM_V2_TEST2, "sim-v2-test2_dblidarnet", SIM_ONLY),
    (SIM_V2_TEST2, "sim-v2-test2_projection"),
    (SIM_V4, "sim-v4_dblidarnet-default", SHIPPED), (SIM_V4, "sim-v4_dblidarnet-v2", SIM_ONLY),
    (SIM_V4, "sim-v4_projection"),
    (REAL, "real-sk_dblidarnet-default", SHIPPED), (REAL, "real-sk_dblidarnet-v2", SIM_ONLY),
    (REAL, "real-sk_projection"),
]
# sha256 of the files under baselines/weights/: a run's label is checked against the checkpoint
# its results.json fingerprinted (a run may have loaded a copy under another name).
WEIGHTS = {SHIPPED: "a4abef8fc658fd680b596ee511daff56aebdf9df570ee7028fefcf5604f70f65",
           SIM_ONLY: "4f24dedf295f8fd9b5f9921d6f5f540d255cfadfad6a0e643f0599e37144857d"}
SEGMENTER_NAMES = {"dblidarnet": "DBLiDARNet (shipped weights)", "projection": "projection baseline",
                   "oracle": "oracle (diagnostic)"}


# -- reading ------------------------------------------------------------------------------------
def load(rel: str | Path) -> dict:
    path = ROOT / rel
    if path.is_dir():
        path = path / "results.json"
    return json.loads(path.read_text())


def rel(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_absolute() else str(path)


def totals(d: dict) -> list[dict]:
    return [t for t in d["totals"] if t["sequence"] == "total"]


def _date(iso: str | None) -> str:
    if not iso:
        return "?"
    try:
        return datetime.fromisoformat(iso).strftime("%Y-%m-%d %H:%M UTC")
    except ValueError:
        return iso


def wall_s(d: dict) -> float | None:
    try:
        return (datetime.fromisoformat(d["finished"]) - datetime.fromisoformat(d["started"])).total_seconds()
    except (KeyError, TypeError, ValueError):
        return None


def stamp(folder: str, d: dict) -> str:
    """One line: where the numbers come from and what the file records of the run."""
    v = d.get("versions") or {}
    vers = ", ".join(f"{k} {v[k]}" for k in ("dtsbench", "torch", "numpy", "python") if k in v)
    machine = d.get("machine")
    where = (", " + describe_machine(machine)) if isinstance(machine, dict) else f" ({describe_machine(None)})"
    # a run written into a temporary folder and copied here: its folder here, not that machine's path
    command, moved = re.subn(r"--out /\S+", f"--out {rel(RESULTS / folder)}", str(d.get("command", "?")))
    copied = " (run into a temporary folder, copied here)" if moved else ""
    return f"`{rel(RESULTS / folder)}/results.json`: `{command}`{copied}, {_date(d.get('started'))}{where}; {vers}"


THREADS = ("`--segmenter-opt threads=1` in a recorded command is `--workers 1` today (one scan at a time on "
           "one thread).")


def source(folder: str, d: dict) -> str:
    """``Source: <stamp>.``, and what a recorded option is called today."""
    return f"Source: {stamp(folder, d)}." + (f" {THREADS}" if "threads=1" in str(d.get("command")) else "")


def _cells(t: dict, scored: list[str]) -> list[str]:
    return [pct(t["iou"].get(c)) for c in scored] + [pct(t["miou"])]


def checkpoint_sha(d: dict) -> str | None:
    """The sha256 of the checkpoint a run loaded (its settings' fingerprint of a .pt file)."""
    fp = (d.get("config") or {}).get("fingerprints") or {}
    return next((v for k, v in fp.items() if k.endswith(".pt")), None)


def segmenter_label(folder: str, d: dict, given: str | None = None) -> str:
    """The row's segmenter: ``given``, or the plugin's name; a label of one of the shipped files
    must be the checkpoint the run fingerprinted (KeyError otherwise)."""
    seg = totals(d)[0]["segmenter"]
    label = given or SEGMENTER_NAMES.get(seg, seg)
    if label in WEIGHTS and checkpoint_sha(d) != WEIGHTS[label]:
        raise KeyError(f"{folder}: labelled {label!r}, but the run loaded sha256 {checkpoint_sha(d)}")
    return label


CANDIDATES = ("A `baselines/weights/candidates/` path in a command held a candidate of the shipped weights' "
              "selection (the candidates are in the git history; a row labelled with a shipped file's name ran a "
              "copy of that file: the run's settings record the checkpoint's sha256).")


def _notes(stamps: list[str], ds: list[dict]) -> str:
    """The stamps as a list, and what a recorded command's options and paths are today."""
    said = [note for note, key in ((THREADS, "threads=1"), (CANDIDATES, "candidates/"))
            if any(key in str(d.get("command")) for d in ds)]
    return "\n".join(f"- {s}" for s in stamps) + "".join(f"\n\n{n}" for n in said)


def _load_rows(rows) -> list[tuple[str, str, str, dict]]:
    """(data label, folder, segmenter label, results) of each row whose results.json exists."""
    out = []
    for label, folder, *name in rows:
        if (RESULTS / folder / "results.json").exists():
            d = load(RESULTS / folder)
            out.append((label, folder, segmenter_label(folder, d, name[0] if name else None), d))
    return out


def fuser_table(rows) -> str:
    """Segmenter x fuser totals per data set, with the change from no fusion and the flip rate."""
    lines, stamps, ds = [], [], []
    scored = None
    for label, folder, seg, d in _load_rows(rows):
        ts = totals(d)
        scored = scored or ts[0]["scored_classes"]
        base = next((t for t in ts if t["fuser"] == "none"), ts[0])
        for t in ts:
            cells = []
            for c in scored + ["mIoU"]:
                a = base["miou"] if c == "mIoU" else base["iou"].get(c)
                b = t["miou"] if c == "mIoU" else t["iou"].get(c)
                text = pct(b)
                if t is not base and a is not None and b is not None:
                    text += f" ({100 * (b - a):+.1f})"
                cells.append(text)
            flip = (t.get("consistency") or {}).get("flip_rate")
            lines.append(f"| {label} | {seg} | {t['fuser']} | " + " | ".join(cells)
                         + f" | {'-' if flip is None else f'{100 * flip:.2f}'} | {t['scored_scans']} |")
        stamps.append(stamp(folder, d))
        ds.append(d)
    head = ("| data | segmenter | fuser | " + " | ".join(scored or []) + " | mIoU | flip rate % | scored scans |\n"
            "|---|---|---|" + "---:|" * (len(scored or []) + 3))
    return (f"{head}\n" + "\n".join(lines) + "\n\nPoint IoU % (intersections and unions summed over every scored "
            "scan: on the simulated KITTI-tracking data the points in the camera's field of view, on SemanticKITTI "
            "every labelled point of the 360-degree scan), in brackets the change from no fusion; '-' = the class is in "
            "neither the ground truth nor the prediction. Flip rate: share of same-surface point pairs of "
            "consecutive scans whose label changes (lower is steadier). Written by `scripts/docs_numbers.py` from:\n\n"
            + _notes(stamps, ds))


# -- blocks -------------------------------------------------------------------------------------
def block_headline() -> str:
    """The shipped weights and the projection baseline on simulated and real data (the README)."""
    return fuser_table(HEADLINE)


def block_earlier_weights() -> str:
    """The simulator-only weights on the same data (their model card)."""
    return fuser_table(EARLIER)


def block_weights_table() -> str:
    """Shipped weights, simulator-only weights and the projection baseline on every data set,
    without fusion and with the Bayes filter (the shipped weights' model card)."""
    lines = ["| data | segmenter | fuser | car | pedestrian | cyclist | background | mIoU |",
             "|---|---|---|---:|---:|---:|---:|---:|"]
    stamps, ds = [], []
    for label, folder, seg, d in _load_rows(WEIGHTS_TABLE):
        for t in totals(d):
            if t["fuser"] in ("none", "bayes"):
                cells = [pct(t["iou"].get(c)) for c in ("car", "pedestrian", "cyclist", "background")]
                lines.append(f"| {label} | {seg} | {t['fuser']} | " + " | ".join(cells) + f" | {pct(t['miou'])} |")
        stamps.append(stamp(folder, d))
        ds.append(d)
    return "\n".join(lines) + "\n\nPoint IoU %. Written by `scripts/docs_numbers.py` from:\n\n" + _notes(stamps, ds)


ADAPTED = "a real-adapted candidate (sim-v2 + sim-v4 + real pseudo-labels)"
# The labelled real frames with DBLiDARNet's options varied (data label, folder, checkpoint label).
REAL_OPTIONS = [
    (REAL, "real-sk_dblidarnet-v2", SIM_ONLY), (REAL, "real-sk_dblidarnet-v2-panorama", SIM_ONLY),
    (REAL, "real-sk_dblidarnet-v2-adaptbn-p4", SIM_ONLY),
    (REAL, "real-sk_dblidarnet-mix", ADAPTED), (REAL, "real-sk_dblidarnet-mix-panorama", ADAPTED),
    (REAL, "real-sk_dblidarnet-mix-adaptbn-p0", ADAPTED), (REAL, "real-sk_dblidarnet-mix-adaptbn-p4", ADAPTED),
]


def block_real_frames_options() -> str:
    """DBLiDARNet's coverage and test-time adaptation on the labelled real frames, no fusion."""
    lines = ["| checkpoint | options | car | pedestrian | cyclist | background | mIoU |",
             "|---|---|---:|---:|---:|---:|---:|"]
    stamps, ds = [], []
    for label, folder, seg, d in _load_rows(REAL_OPTIONS):
        opts = {k: v for k, v in d["config"]["segmenter_opts"].items() if k not in ("weights", "threads")}
        t = next(t for t in totals(d) if t["fuser"] == "none")
        cells = [pct(t["iou"].get(c)) for c in ("car", "pedestrian", "cyclist", "background")]
        what = " ".join(f"`{k}={v}`" for k, v in opts.items()) or "`coverage=full` (the default)"
        lines.append(f"| {seg} | {what} | " + " | ".join(cells) + f" | {pct(t['miou'])} |")
        stamps.append(stamp(folder, d))
        ds.append(d)
    return ("\n".join(lines) + "\n\nPoint IoU % on the 3 labelled SemanticKITTI 00 frames (every point of the "
            "turn). `coverage=panorama` was one pass of the network over a 360-degree image (removed). "
            "Written by `scripts/docs_numbers.py` from:\n\n"
            + _notes(stamps, ds))


def block_real_confusion() -> str:
    """Point confusion on the labelled real frames: shipped weights, simulator-only weights, baseline."""
    names = ["background", "car", "pedestrian", "cyclist"]
    out, stamps, ds = [], [], []
    for label, folder, seg, d in _load_rows([r for r in WEIGHTS_TABLE if r[0] == REAL]):
        rec = [r for r in d["records"] if r["fuser"] == "none"]
        conf = [[sum(r["confusion"][i][j] for r in rec) for j in range(4)] for i in range(4)]
        out += [f"**{seg}**, no fusion:", "", "| truth \\ predicted | " + " | ".join(names) + " |",
                "|---|" + "---:|" * 4]
        out += [f"| {n} | " + " | ".join(f"{v:,}" for v in row) + " |" for n, row in zip(names, conf)]
        out.append("")
        stamps.append(stamp(folder, d))
        ds.append(d)
    return ("\n".join(out) + "\nPoints of the 3 labelled SemanticKITTI 00 frames; rows: ground truth, columns: "
            "prediction. Written by `scripts/docs_numbers.py` from:\n\n" + _notes(stamps, ds))


SIM_TO_REAL = ROOT / "docs" / "data" / "sim_to_real.json"


def block_sim_to_real() -> str:
    """What differs between simulated and real range images, and what each difference costs the
    simulator-only weights (docs/data/sim_to_real.json)."""
    d = json.loads(SIM_TO_REAL.read_text())
    m = d.get("machine") or {}
    w = next(e for e in d["weights"] if e["name"] == "dblidarnet-sim-v2-kitti-tracking.pt")
    seen = ", ".join(f"{k} {'-' if v is None else f'{100 * v:.1f} %'}" for k, v in d["in_front_view"].items())
    lines = [f"Filled pixels of the `{d['view']}` range image: real {100 * d['fill']['real']:.1f} %, simulated "
             f"{100 * d['fill']['sim']:.1f} % ({d['real_frames']} real scans of `../shared/data`, {d['sim_frames']} "
             f"of the sim-v2 train split). Share of each class's labelled SemanticKITTI points that a 90-degree "
             f"front view sees: {seen}.", "",
             "The simulator-only weights on the labelled real frames with one input changed "
             "(point IoU %, the whole turn):", "",
             "| input | background | car | pedestrian | cyclist |", "|---|---:|---:|---:|---:|"]
    for name, iou in w["ablation"].items():
        lines.append(f"| {name} | " + " | ".join(f"{v:.1f}" for v in iou) + " |")
    lines += ["", f"Measured by `scripts/sim_to_real.py` (removed after the study; "
              f"`git show 7c770ea:scripts/sim_to_real.py`) into `docs/data/sim_to_real.json`, "
              f"{_date(m.get('date'))}, {describe_machine(m)}."]
    return "\n".join(lines)


def _stage_rows(d: dict) -> tuple[list[str], dict]:
    ts = totals(d)
    first = ts[0]["timings_ms"]
    rows = [f"| read | {first['read']:.1f} |", f"| segment ({ts[0]['segmenter']}) | {first['segment']:.1f} |"]
    for t in ts:
        rows.append(f"| fuse: {t['fuser']} | {t['timings_ms']['fuse']:.1f} |")
    return rows, first


def _main_job(folder: str):
    """The reference run's totals by fuser, the none / bayes stage medians, the scan count and
    the main job's (none + bayes) sum of per-scan medians."""
    d = load(RESULTS / folder)
    ts = {t["fuser"]: t for t in totals(d)}
    none, bayes = ts["none"]["timings_ms"], ts["bayes"]["timings_ms"]
    per_scan = none["read"] + none["segment"] + none["fuse"] + none["score"] + bayes["fuse"] + bayes["score"]
    return d, ts, none, bayes, ts["none"]["scans"], per_scan


def block_main_job_cost() -> str:
    """What `evaluate --segmenter dblidarnet --fuser none,bayes` costs, from the reference run."""
    folder = "dblidarnet"
    d, ts, none, bayes, scans, per_scan = _main_job(folder)
    wall = wall_s(d)
    rows, _ = _stage_rows(d)
    lines = [
        "| stage | median ms per scan |", "|---|---:|", *rows,
        f"| score (per fuser) | {none['score']:.1f} |",
        "",
        f"The reference run ({len(ts)} fusers, {scans} scans) took **{wall:.0f} s** from start to finish"
        if wall is not None else f"The reference run ({len(ts)} fusers, {scans} scans):",
        f"(segmenter once per scan, every fuser on its output). For the main job's two fusers the medians add up to "
        f"{per_scan:.0f} ms a scan, about **{per_scan * scans / 1000:.0f} s** for the {scans} scans "
        "(a sum of medians, not a measured run).",
        "",
        f"{source(folder, d)} Time it on your machine with `dtsbench bench --json` (per stage) "
        "or `time dtsbench evaluate ...` (the whole job).",
    ]
    return "\n".join(lines)


def block_main_job_cost_short() -> str:
    """The README's one paragraph on what the main job costs (from the same reference run)."""
    folder = "dblidarnet"
    d, ts, none, bayes, scans, per_scan = _main_job(folder)
    wall = wall_s(d)
    return (f"Later runs: the evaluation streams {scans} scans; per scan DBLiDARNet takes {none['segment']:.0f} ms "
            f"and the Bayes filter {bayes['fuse']:.0f} ms (medians), about {per_scan * scans / 1000:.0f} s for "
            f"the two fusers (a sum of medians; the recorded four-fuser run took {wall:.0f} s end to end). "
            "A first run also generates the simulated test split into the cache and compiles the numba "
            "kernels, once each. "
            f"From {stamp(folder, d)}. `dtsbench bench --json` times your machine."
            + (f" {THREADS}" if "threads=1" in str(d.get("command")) else ""))


FIRST_RUN = ROOT / "docs" / "data" / "first_run.json"


def block_first_run() -> str:
    """The main job on a fresh machine (scripts/bench_first_run.py -> docs/data/first_run.json)."""
    if not FIRST_RUN.exists():
        return ("First run on a fresh machine: not measured yet (`python scripts/bench_first_run.py` times the "
                "generation of the test split, the first evaluation and a later one into `docs/data/first_run.json`).")
    d = json.loads(FIRST_RUN.read_text())
    m = d.get("machine") or {}
    v = d.get("versions") or {}
    return (f"On a fresh machine the first run takes **{d['first_evaluate_s'] / 60:.1f} min** (it generates "
            f"the simulated test split, {d['test_split_bytes'] / 1e6:.0f} MB, and compiles the numba kernels, once "
            f"each; its longest silence between two printed lines: {d['first_longest_silence_s']:.0f} s); later "
            f"runs {d['later_evaluate_s']:.0f} s"
            + (f", where the table's ms/scan (one scan's median latency, the default plan) read "
               + ", ".join(f"{f} {ms:.0f} ms" for f, ms in d["later_ms_per_scan"].items())
               if d.get("later_ms_per_scan") else "")
            + (f". The README's whole first command, set-up included (`{d['first_command']}` in a new virtual "
               f"environment): **{d['first_command_s'] / 60:.1f} min**, longest silence "
               f"{d['first_command_longest_silence_s']:.0f} s" if d.get("first_command_s") else "")
            + f". Measured by `python scripts/bench_first_run.py{' --setup' if d.get('first_command_s') else ''}` "
            f"(`docs/data/first_run.json`), {_date(d.get('date'))}, {describe_machine(m)}; dtsbench "
            f"{v.get('dtsbench', '?')}, torch {v.get('torch', '?')}.")


CONSISTENCY = ROOT / "docs" / "data" / "consistency_results.json"


def block_figure_consistency() -> str:
    """The caption of docs/figures/consistency.png: the run scripts/make_figures.sh drew it from."""
    if not CONSISTENCY.exists():
        return ("`consistency.png` was drawn before `scripts/make_figures.sh` kept the run behind it; "
                "`bash scripts/make_figures.sh` redraws it and writes that run to `docs/data/consistency_results.json`.")
    d = json.loads(CONSISTENCY.read_text())
    ts = totals(d)
    v = d.get("versions") or {}
    parts = []
    for t in ts:
        s = (t.get("streaming") or {}).get("stream_miou")
        parts.append(f"{t['fuser']} {pct(t['miou'])}" + ("" if s is None else f" / {pct(s)}"))
    return (f"`consistency.png` is drawn from `docs/data/consistency_results.json`: `{d.get('command', '?')}`, "
            f"{_date(d.get('started'))}; dtsbench {v.get('dtsbench', '?')}, torch {v.get('torch', '?')}. "
            f"Totals, mIoU offline / streaming (%): " + ", ".join(parts) + ".")


def block_stage_times() -> str:
    """Per-stage medians of both reference runs side by side (the Performance page)."""
    out = []
    for folder in ("dblidarnet", "fusers_projection"):
        path = RESULTS / folder / "results.json"
        if not path.exists():
            continue
        d = load(RESULTS / folder)
        rows, first = _stage_rows(d)
        ts = totals(d)
        out += [f"**{SEGMENTER_NAMES.get(ts[0]['segmenter'], ts[0]['segmenter'])}** "
                f"({ts[0]['scans']} scans; end to end with no fusion {first['end_to_end']:.1f} ms, "
                f"{1000 / first['end_to_end']:.1f} scans/s)", "",
                "| stage | median ms per scan |", "|---|---:|", *rows, "",
                source(folder, d), ""]
    return "\n".join(out).rstrip()


def block_fusers_reference() -> str:
    """The reference run's totals per fuser with VC_5, and the Bayes filter's gain per sequence."""
    folder = "dblidarnet"
    d = load(RESULTS / folder)
    ts = totals(d)
    scored = ts[0]["scored_classes"]
    lines = ["| fuser | " + " | ".join(scored) + " | mIoU | background | flip rate % | VC_5 % | fuse ms |",
             "|---|" + "---:|" * (len(scored) + 5)]
    for t in ts:
        c = t.get("consistency") or {}
        lines.append(f"| {t['fuser']} | " + " | ".join(_cells(t, scored)) + f" | {pct(t['iou'].get('background'))} | "
                     f"{pct(c.get('flip_rate'))} | {pct(c.get('vc5'))} | {t['timings_ms']['fuse']:.1f} |")
    lines += ["", "Per sequence, none -> bayes (IoU %, change):", "",
              *change_by_sequence(d["records"], scored, "none", "bayes")]
    lines += ["", source(folder, d)]
    return "\n".join(lines)


def _sweep(folder: str) -> list[str]:
    d = load(RESULTS / folder)
    ts = totals(d)
    scored = ts[0]["scored_classes"]
    base = next((t for t in ts if t["fuser"] == "none"), ts[0])
    lines = ["| configuration | " + " | ".join(scored) + " | mIoU | gain vs none | fuse ms |",
             "|---|" + "---:|" * (len(scored) + 3)]
    for t in ts:
        lines.append(f"| {t['fuser']} | " + " | ".join(_cells(t, scored))
                     + f" | {100 * (t['miou'] - base['miou']):+.1f} | {t['timings_ms']['fuse']:.1f} |")
    lines += ["", source(folder, d)]
    return lines


def block_bayes_sweep() -> str:
    """The study behind the Bayes filter's defaults (projection baseline, 4 x 50 scans)."""
    return "\n".join(_sweep("fusers_projection_sweep") + [""] + _sweep("fusers_projection_clamp") + [
        "", "`fuser_sweep.py` was `scripts/fuser_sweep.py`, removed after the study (`git show "
        "7c770ea:scripts/fuser_sweep.py`); `dtsbench sweep` runs such a grid now."])


def block_projection_baseline() -> str:
    """The projection baseline without fusion on real and simulated data."""
    lines = ["| data | car | pedestrian | cyclist | mIoU | scored scans |", "|---|---:|---:|---:|---:|---:|"]
    srcs, ds = [], []
    for label, folder in (("SemanticKITTI 00 (real, its defaults were tuned on these frames)",
                           "real-sk_projection"),
                          ("sim-v2 test split (simulated)", "fusers_projection")):
        if not (RESULTS / folder / "results.json").exists():
            continue
        d = load(RESULTS / folder)
        t = next(t for t in totals(d) if t["fuser"] == "none")
        lines.append(f"| {label} | " + " | ".join(_cells(t, t["scored_classes"])) + f" | {t['scored_scans']} |")
        srcs.append(stamp(folder, d))
        ds.append(d)
    return "\n".join(lines + ["", "Sources:", "", _notes(srcs, ds)])


def block_rosbag_memory() -> str:
    """Memory of reading ROS bags (docs/bench_rosbag.json)."""
    path = ROOT / "docs" / "bench_rosbag.json"
    d = json.loads(path.read_text())
    m = d.get("machine") or {}
    lines = ["| storage | mode | bag MiB | scans | reading adds MiB | read MiB/s |", "|---|---|---:|---:|---:|---:|"]
    for r in d["rows"]:
        lines.append(f"| {r['storage']} | {r['mode']} | {r['bag_mib']:.0f} | {r['scans']} | "
                     f"{r['reading_adds_mib']:.1f} | {r['read_mib_per_s']:.0f} |")
    where = describe_machine(m)
    lines += ["", f"Source: `docs/bench_rosbag.json`, measured by `scripts/bench_rosbag.py` (removed after the "
              f"study; `git show 7c770ea:scripts/bench_rosbag.py`), {_date(d.get('date'))}, "
              f"{where}, python {m.get('python', '?')}{'' if 'load' in where else ' (load not recorded)'}. "
              "Mode control holds the bag's bytes in memory first."]
    return "\n".join(lines)


SCALING = ROOT / "docs" / "data" / "scaling.json"
CONTENTION = ROOT / "docs" / "data" / "contention.json"


def block_scaling() -> str:
    """Workers side by side and per-scan times with a competing job (scripts/measure_scaling.sh)."""
    if not SCALING.exists() or not CONTENTION.exists():
        return "Not measured yet: `bash scripts/measure_scaling.sh` writes `docs/data/scaling.json` and `contention.json`."
    d, c = json.loads(SCALING.read_text()), json.loads(CONTENTION.read_text())
    m = d.get("machine_before") or {}
    lines = ["| `--workers` | scans | wall s | scans/s | scaling |", "|---:|---:|---:|---:|---:|"]
    for r in d["workers"]:
        lines.append(f"| {r['workers']} | {r['scans']} | {r['wall_s']:.1f} | {r['scans_per_s']:.2f} | "
                     f"{r['scaling']:.2f}x |")
    lines += ["", f"Records identical for every count: {'yes' if d.get('identical') else 'NO'}. "
              f"`dtsbench bench --workers 1,2 --max-frames 100 --fuser none,bayes` (`docs/data/scaling.json`), "
              f"{_date(d.get('date'))}, {m.get('cpu', '?')}, {m.get('usable_cores', '?')} cores, "
              f"load {(m.get('load_1_5_15') or ['?'])[0]} before.", "",
              f"| plan | stage | quiet ms (before / after) | with a {c.get('competitor_threads', '?')}-thread "
              "CPU-bound job, ms | ratio |", "|---|---|---:|---:|---:|"]
    plans = c.get("plans")
    recorded = plans is None   # written before the plan replaced --segment-workers
    if recorded:
        plans = {RECORDED_MODES[k]: v for k, v in c["modes"].items() if k in RECORDED_MODES}
    for name, p in plans.items():
        for stage, st in p["stages"].items():
            q = st["quiet_ms"]
            lines.append(f"| {PLAN_LABELS[name]} | {stage} | {q[0]:.1f} / {q[1]:.1f} | {st['loaded_ms']:.1f} | "
                         f"{st['ratio']:.2f}x |")
    mc = c.get("machine_before") or {}
    said = [f"{PLAN_LABELS[name]}: latency end to end {p['end_to_end_ratio']:.2f}x, wall clock per scan "
            f"{p['wall_ratio']:.2f}x" for name, p in plans.items() if p.get("wall_ratio")]
    opts = " ".join(c.get("bench_options", []))
    lines += ["", f"Medians of {c.get('frames', '?')} scans of `dtsbench bench{' ' + opts if opts else ''}` with each "
              f"plan, quiet, loaded, quiet again (`python scripts/bench_contention.py`, `docs/data/contention.json`), "
              f"{_date(c.get('date'))}, load {(mc.get('load_1_5_15') or ['?'])[0]} before; "
              f"{'; '.join(said)} (limit {c.get('limit', '?')}x)."
              + (" Recorded with `--segment-workers 0` and `2`, the serial plan on the free cores and the threads "
                 "plan of today (`git show 7c770ea:scripts/bench_contention.py`); its third mode, a two-stage "
                 "pipeline, is gone." if recorded else "")]
    return "\n".join(lines)


# contention.json's plans, as scripts/bench_contention.py names them
PLAN_LABELS = {"serial": "serial, one thread", "free": "serial, free cores", "threads": "threads"}
# a contention.json recorded with --segment-workers: mode -> plan (mode 1, the pipeline, is gone)
RECORDED_MODES = {"0": "free", "2": "threads"}


REPLAY = {"real SemanticKITTI, sequence 00": ROOT / "docs" / "data" / "replay_speed.json",
          "embedded benchmark, test 0000": ROOT / "docs" / "data" / "replay_speed_sim.json"}


def block_replay_speed() -> str:
    """Predictions replayed through the Bayes filter on one thread, quiet and beside a competing
    CPU-bound process (scripts/bench_contention.py --plans serial --threads 1)."""
    lines = ["| data | points a scan | scans timed | end to end ms quiet (first / last run) | beside a competing "
             "process | end to end / reading | wall clock scans/s quiet / with it |", "|---|---:|---:|---:|---:|---:|---:|"]
    notes = []
    for label, path in REPLAY.items():
        if not path.exists():
            continue
        d = json.loads(path.read_text())
        p = d["plans"]["serial"]
        st = p["stages"]
        e2e, wall = st["end_to_end"], st["wall_per_scan"]
        reading = min(st["read"]["quiet_ms"]) + min(st["segment"]["quiet_ms"])
        lines.append(f"| {label} | {p['points_median']:,} | {p['scans']} | {e2e['quiet_ms'][0]:.1f} / "
                     f"{e2e['quiet_ms'][1]:.1f} | {e2e['loaded_ms']:.1f} | {min(e2e['quiet_ms']) / reading:.1f}x | "
                     f"{1000 / max(wall['quiet_ms']):.1f} / {1000 / wall['loaded_ms']:.1f} |")
        notes.append(f"`{rel(path)}` {_date(d.get('date'))}, {describe_machine(d.get('machine_before'))}")
    if not notes:
        return "Not measured yet: `python scripts/bench_contention.py --plans serial --threads 1 ...` writes it.\n"
    return "\n".join(lines + ["", "Medians; wall clock: the slower of the two quiet runs. `python "
                               "scripts/bench_contention.py --plans serial --threads 1 --frames N --segmenter "
                               "predictions --segmenter-opt path=P --fuser bayes --data DATA --out FILE`, P the "
                               "projection baseline's `--save-probabilities` on DATA: " + "; ".join(notes) + "."])


REPRODUCE = ROOT / "docs" / "data" / "reproduce_table4_smoke.json"
REPRODUCE3 = ROOT / "docs" / "data" / "reproduce_table3_smoke.json"
PAPER_SCALE = {"table4": 7561 / 2, "table2": 8057}
"""Training frames per unit at paper scale: a Table IV fold trains on half of KITTI tracking's 20
sequences of Table IV (7,561 of its 8,008 training scans, 0001 left out), Table II on SqueezeSeg's
8,057-scan train list (the sets' published sizes)."""


def block_reproduce_cost() -> str:
    """What `dtsbench reproduce table4` cost in the smoke run, and paper-scale training estimated
    from its seconds per step (docs/data/reproduce_table4_smoke.json)."""
    if not REPRODUCE.exists():
        return "Not measured yet: run the smoke command above with `--out` and copy its results.json here.\n"
    d = json.loads(REPRODUCE.read_text())
    done, mc = d["done"], d.get("machine")
    wall = sum(u["wall_s"] for u in done)
    per_step = sum(u["seconds_per_step"] for u in done) / len(done)
    steps = d["recipe"]["epochs"] * PAPER_SCALE["table4"] / d["recipe"]["batch_size"]
    command = re.sub(r"--out \S+", "--out OUT", d["command"])   # where it wrote is this machine's business
    return (f"Measured: `{command}` took {wall / 60:.1f} min for its {len(done)} folds "
            f"({_date(d.get('started'))}, {describe_machine(mc)}; "
            f"`{rel(REPRODUCE)}`), {per_step:.1f} s of training wall time per step at 64x324, batch 2 (with so "
            "few steps the final validation and the checkpoint writes are in it, and the load recorded "
            "slows it: an upper bound).\n\n"
            f"Estimate, not a measurement: paper scale is {d['recipe']['epochs']} epochs of about "
            f"{PAPER_SCALE['table4']:.0f} frames per fold, {steps:.0f} steps per fold; at the smoke run's "
            f"seconds per step that is at most about {2 * steps * per_step / 3600:.0f} h of training for Table IV on this CPU "
            f"(Table II: {d['recipe']['epochs'] * PAPER_SCALE['table2'] / 2:.0f} steps at 64x512, more per step). "
            "No GPU was available to measure; time one with `--steps 200 --device cuda` and scale the same way.\n"
            + _table3_cost())


def _table3_cost() -> str:
    """The table3 smoke run's time and its presets' seconds per step (docs/data/reproduce_table3_smoke.json)."""
    if not REPRODUCE3.exists():
        return ""
    d = json.loads(REPRODUCE3.read_text())
    done = d["done"]
    wall, train = sum(u["wall_s"] for u in done), sum(u["train_minutes"] * 60 for u in done)
    steps = ", ".join(f"{u['row']} {u['seconds_per_step']:.1f}" for u in done)
    command = re.sub(r"--out \S+", "--out OUT", d["command"])
    return (f"\nMeasured: `{command}` took {wall / 60:.1f} min for its {len(done)} presets "
            f"({_date(d.get('started'))}, {describe_machine(d.get('machine'))}; `{rel(REPRODUCE3)}`), "
            f"{100 * train / wall:.0f} % of it training; seconds per step at 64x512, batch 2: {steps}. "
            "On a 2-core CPU the twenty steps of each preset are what the smoke run costs.\n")


BLOCKS = {
    "scaling": block_scaling,
    "headline": block_headline,
    "earlier_weights": block_earlier_weights,
    "weights_table": block_weights_table,
    "main_job_cost": block_main_job_cost,
    "main_job_cost_short": block_main_job_cost_short,
    "first_run": block_first_run,
    "figure_consistency": block_figure_consistency,
    "stage_times": block_stage_times,
    "fusers_reference": block_fusers_reference,
    "bayes_sweep": block_bayes_sweep,
    "projection_baseline": block_projection_baseline,
    "real_frames_options": block_real_frames_options,
    "real_confusion": block_real_confusion,
    "sim_to_real": block_sim_to_real,
    "rosbag_memory": block_rosbag_memory,
    "reproduce_cost": block_reproduce_cost,
    "replay_speed": block_replay_speed,
}

_BLOCK = re.compile(r"(<!-- numbers:(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /numbers:(?P=name) -->)", re.S)


def pages() -> list[Path]:
    return ([ROOT / "README.md"] + sorted((ROOT / "docs").rglob("*.md"))
            + sorted((ROOT / "baselines" / "weights").glob("MODEL_CARD*.md")))


def render(text: str, where: str = "") -> str:
    """``text`` with every numbers block rewritten; an unknown name raises KeyError."""
    cache: dict[str, str] = {}

    def sub(m: re.Match) -> str:
        name = m.group("name")
        if name not in BLOCKS:
            raise KeyError(f"{where}: unknown numbers block {name!r} (known: {', '.join(BLOCKS)})")
        if name not in cache:
            cache[name] = BLOCKS[name]().rstrip("\n") + "\n"
        return m.group(1) + cache[name] + m.group(4)

    return _BLOCK.sub(sub, text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 if a block is stale")
    ap.add_argument("files", nargs="*", type=Path, help="pages to rewrite (default README.md and docs/**/*.md)")
    args = ap.parse_args(argv)
    stale = []
    for path in args.files or pages():
        text = path.read_text()
        new = render(text, rel(path.resolve()))
        if new != text:
            stale.append(rel(path.resolve()))
            if not args.check:
                path.write_text(new)
    if args.check and stale:
        print("docs_numbers: stale numbers in " + ", ".join(stale)
              + " (run: python scripts/docs_numbers.py)", file=sys.stderr)
        return 1
    if not args.check:
        print("docs_numbers: rewrote " + (", ".join(stale) if stale else "nothing (all current)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
