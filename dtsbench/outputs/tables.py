"""The terminal tables of an evaluation and a benchmark (rich): the paper's Table IV, totals, temporal consistency, stage times.

IoU is shown in percent with one decimal, as the paper does; a class absent from a sequence's ground truth
and predictions shows "-"; the diagnostic oracle is named "oracle (diagnostic)"; every table fits ``TABLE_WIDTH``.
"""
from __future__ import annotations

from typing import Any, Iterable

from dtsbench.metrics.bootstrap import excludes_zero


def pct(v: float | None) -> str:
    return "-" if v is None else f"{100.0 * v:.1f}"


def gain(a: float | None, b: float | None) -> str:
    return "-" if a is None or b is None else f"{100.0 * (b - a):+.1f}"


def change_by_sequence(records: list[dict[str, Any]], scored: list[str], base: str, other: str) -> list[str]:
    """A markdown table: per sequence, each scored class's IoU % under fuser ``base`` -> ``other``
    and the change in points; sequences missing either fuser are left out."""
    by = {(r["sequence"], r["fuser"]): r for r in records}
    lines = ["| sequence | " + " | ".join(scored) + " |", "|---" * (len(scored) + 1) + "|"]
    for s in sorted({r["sequence"] for r in records}):
        a, b = by.get((s, base)), by.get((s, other))
        if a is None or b is None:
            continue
        cells = [f"{pct(a['iou'].get(c))} -> {pct(b['iou'].get(c))} ({gain(a['iou'].get(c), b['iou'].get(c))})"
                 if a["iou"].get(c) is not None and b["iou"].get(c) is not None else "-" for c in scored]
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    return lines


def seg_title(records: list[dict[str, Any]]) -> str:
    r = records[0]
    return r["segmenter"] + (" (diagnostic)" if r.get("diagnostic") else "")


MIOU_NOTE = ("mIoU: mean IoU over the scored classes present in a sequence's ground truth or predictions "
             "(a class absent from both is left out, shown '-').")
OFFICIAL_NOTE = ("official mIoU: the SemanticKITTI API's mean (evaluate_semantics.py) over all {n} classes, "
                 "an absent class counting 0.")


def _miou_caption(records: list[dict[str, Any]]) -> str:
    first = records[0] if records else {}
    official = " " + OFFICIAL_NOTE.format(n=len(first.get("scored_classes", []))) if "miou_official" in first else ""
    return MIOU_NOTE + official


TABLE_WIDTH = 100
"""Columns every table fits: the paper's 4 classes with any number of fusers, 19 with up to 5."""


def _ci_note(records: list[dict[str, Any]]) -> str:
    b = next((r["bootstrap"] for r in records if "bootstrap" in r), None)
    return "" if b is None else (f" *: the gain's {100 * b['level']:g}% paired bootstrap interval excludes 0 ({b['resamples']} "
            f"resamples over {b['unit']}s, seed {b['seed']}).")


def iou_table(records: list[dict[str, Any]], totals: list[dict[str, Any]] | None = None):
    """The paper's Table IV: per sequence, each fuser's class IoU with its gain over the first fuser in
    brackets (the best bold), the totals last. With many classes (semantic-kitti-19) a row is one
    (sequence, class) and a column one fuser, so that the width does not grow with the classes."""
    from rich.table import Table
    if not records:
        return Table(title="no records")
    fusers = list(dict.fromkeys(r["fuser"] for r in records))
    scored = records[0]["scored_classes"]
    seqs = list(dict.fromkeys(r["sequence"] for r in records))
    by = {(r["sequence"], r["fuser"]): r for r in list(records) + list(totals or [])}
    base = fusers[0]
    means = ["mIoU"] + (["official mIoU"] if "miou_official" in records[0] else [])
    gains = len(fusers) > 1
    caption = _miou_caption(records) + (f" In brackets: the change from {base}." if gains else "")
    caption += _ci_note(list(records) + list(totals or [])) if gains else ""
    table = Table(title=f"Class IoU (%) per sequence: segmenter {seg_title(records)}, on {records[0]['classes']}",
                  caption=caption)

    def value(s, f, c):
        rec = by.get((s, f))
        if rec is None:
            return None
        return rec["miou"] if c == "mIoU" else rec.get("miou_official") if c == "official mIoU" else rec["iou"].get(c)

    def cell(s, f, c):
        v, rec = value(s, f, c), by.get((s, f))
        ci = None if rec is None else rec.get("miou_gain_ci") if c == "mIoU" else (rec.get("gain_ci") or {}).get(c)
        text, b = pct(v), value(s, base, c)
        if gains and f != base and v is not None and b is not None:   # the gain, * where its interval excludes 0
            text += f" ({gain(b, v)})" + ("*" if excludes_zero(ci) else "")
        top = max((x for x in (value(s, g, c) for g in fusers) if x is not None), default=None)
        return f"[bold]{text}[/bold]" if gains and v is not None and v == top else text

    rows = seqs + (["total"] if totals else [])
    columns = scored + means
    by_fuser_rows = len(columns) <= 6  # few classes: one column per class; many: one per fuser
    table.add_column("Seq.", justify="left")
    table.add_column("fuser" if by_fuser_rows else "class", justify="left")
    for c in columns if by_fuser_rows else fusers:
        table.add_column(c, justify="right")
    for s in rows:
        if s == "total" or s != rows[0]:
            table.add_section()
        if by_fuser_rows:
            for f in fusers:
                if (s, f) in by:
                    table.add_row(s if f == fusers[0] else "", f, *[cell(s, f, c) for c in columns])
        else:
            for i, c in enumerate(columns):
                table.add_row(s if i == 0 else "", c, *[cell(s, f, c) for f in fusers])
    return table


def totals_table(totals: list[dict[str, Any]], class_names: list[str]):
    """Totals per fuser: every class (background included), mIoU over the scored classes, speed; for
    many classes (semantic-kitti-19) one row per class, so that the table fits ``TABLE_WIDTH``."""
    from rich.table import Table
    official = bool(totals) and "miou_official" in totals[0]
    seg = seg_title(totals) if totals else ""
    table = Table(title=f"Totals (intersections and unions summed over all sequences): segmenter {seg}",
                  caption=_miou_caption(totals))
    means = [("mIoU", lambda r: pct(r["miou"]))] + [("official mIoU", lambda r: pct(r.get("miou_official")))] * official

    def ms(r):
        v = (r.get("timings_ms") or {}).get("end_to_end")
        return "-" if v is None else f"{v:.1f}"

    tail = [("scans (scored)", lambda r: f"{r['scans']} ({r['scored_scans']})"), ("ms/scan", ms)]
    if len(class_names) + len(means) <= 7:
        # the segmenter (one per run) leads the caption, not a column: the width goes to the classes
        table.title = "Totals (intersections and unions summed over all sequences)"
        table.caption = f"Segmenter {seg}. " + table.caption
        table.add_column("fuser")
        for name in [*class_names, *(name for name, _ in means + tail)]:
            table.add_column(name, justify="right")
        for r in totals:
            table.add_row(r["fuser"], *[pct(r["iou"].get(n)) for n in class_names],
                          *[get(r) for _, get in means + tail])
    else:
        table.add_column("")
        for r in totals:
            table.add_column(r["fuser"], justify="right")
        for n in class_names:
            table.add_row(n, *[pct(r["iou"].get(n)) for r in totals])
        table.add_section()
        for name, get in means + tail:
            table.add_row(name, *[get(r) for r in totals])
    return table


def extra_tables(totals: list[dict[str, Any]], exclude: Iterable[str] = ()):
    """One table per extra scorer: the top-level scalar values of its total per fuser
    (nested per-class values and raw counts stay in results.json / results.csv)."""
    from rich.table import Table
    known = {"sequence", "segmenter", "fuser", "diagnostic", "classes", "iou", "miou", "miou_official", "scans",
             "scored_scans", "scored_points", "timings_ms", "timings_mean_ms", "scans_per_s",
             "confusion", "sequences", "scored_classes", "bootstrap", "scan_counts"} | set(exclude)
    tables = []
    for name in dict.fromkeys(k for r in totals for k, v in r.items() if k not in known and isinstance(v, dict)):
        flat_rows = [(r["fuser"], {k: v for k, v in (r.get(name) or {}).items()
                                   if (isinstance(v, (int, float)) and not isinstance(v, bool)) or v is None})
                     for r in totals]
        keys = list(dict.fromkeys(k for _, flat in flat_rows for k in flat))
        if not keys:
            continue
        t = Table(title=f"{name} (totals)")
        t.add_column("fuser")
        for k in keys:
            t.add_column(k, justify="right")
        for f, flat in flat_rows:
            t.add_row(f, *[("-" if flat.get(k) is None else f"{flat[k]:.4g}") for k in keys])
        tables.append(t)
    return tables


def replay_ratio(result: dict[str, Any]) -> float | None:
    """End to end over reading alone (the scan and, for ``--segmenter predictions``, its file):
    what the fusers and scoring cost on top of replaying a network's outputs."""
    st = result["stages"]
    read = sum(st[k]["median_ms"] for k in ("read", "segment") if k in st)
    return st["end_to_end"]["median_ms"] / read if "end_to_end" in st and read > 0 else None


def bench_table(result: dict[str, Any]):
    from rich.table import Table
    t = Table(title=(f"dtsbench bench: {seg_title([result])} + {', '.join(result['fusers'])}, sequence {result['sequence']}, "
                     f"{result['scans']} scans of ~{result['points_median']} points"))
    for name, justify in (("stage", "left"), ("median ms", "right"), ("scans/s", "right")):
        t.add_column(name, justify=justify)
    order = ["read", "project", "segment"] + [k for k in result["stages"] if k.startswith("fuse:")] + \
        [k for k in result["stages"] if k.startswith("score:")] + ["end_to_end"]
    for k in (k for k in order if k in result["stages"]):
        st = result["stages"][k]
        label = {"project": f"project ({result.get('view')}; inside segment)", "end_to_end": "end to end"}.get(k, k)
        if k == "end_to_end":
            t.add_section()
        t.add_row(label, f"{st['median_ms']:.2f}", "-" if st["scans_per_s"] is None else f"{st['scans_per_s']:.1f}")
    wall = result.get("wall_per_scan_ms")
    if wall is not None:
        t.add_row("wall clock per scan (mean)", f"{wall:.2f}", f"{1000.0 / wall:.1f}")
    ratio = replay_ratio(result)
    if ratio is not None:
        t.add_row("end to end / reading (read + segment)", f"{ratio:.2f}x", "")
    rtf = result.get("real_time_factor")
    t.caption = (f"real-time factor vs a {result['sensor_hz']:g} Hz sensor: "
                 + ("-" if rtf is None else f"{rtf:.2f}x") + " of latency (end to end)"
                 + ("" if wall is None else f", {1000.0 / wall / result['sensor_hz']:.2f}x of throughput (wall clock)")
                 + " (above 1: faster than the sensor)")
    return t


def backends_table(rows: list[dict[str, Any]]):
    """DBLiDARNet's inference backends side by side (``dtsbench.segmenters.dblidarnet.speed.compare_backends`` rows)."""
    import torch
    from rich.table import Table
    t = Table(title=f"DBLiDARNet CPU inference, batch 1, float32, {torch.get_num_threads()} torch thread(s), "
                    "runners alternated in one run")
    for name, justify in (("size", "left"), ("backend", "left"), ("median ms", "right"),
                          ("vs plain", "right"), ("max |logit diff|", "right"), ("arg-max agree", "right"),
                          ("page faults a call", "right")):
        t.add_column(name, justify=justify)
    for r in rows:
        t.add_row(r["size"], r["runner"], f"{r['median_ms']:.0f}", f"{r['ratio_vs_plain']:.2f}x",
                  f"{r['max_abs_diff']:.1e}", f"{100 * r['argmax_agreement']:.2f} %", str(r["page_faults"]))
    n = rows[0].get("repeats", "?") if rows else 0  # compare_backends gives every row the same count
    t.caption = f"{n} repeat(s); each repeat runs every backend once; vs plain: median of the per-repeat ratios"
    return t


def temporal_table(records: list[dict[str, Any]], totals: list[dict[str, Any]] | None = None):
    """Per sequence and fuser (one row each, so the width does not grow with the fusers): mIoU
    beside flip rate, VC_n and (``--clock stream``) streaming mIoU."""
    from rich.table import Table
    rows_in = list(records) + list(totals or [])
    if not any("consistency" in r or "streaming" in r for r in rows_in):
        return None
    fusers = list(dict.fromkeys(r["fuser"] for r in rows_in))
    seqs = list(dict.fromkeys(r["sequence"] for r in rows_in))
    by = {(r["sequence"], r["fuser"]): r for r in rows_in}
    vc_keys = list(dict.fromkeys(k for r in rows_in for k in (r.get("consistency") or {})
                                 if k.startswith("vc") and not k.endswith("_per_class")))
    stream = any("streaming" in r for r in rows_in)
    cols = [("mIoU", lambda r: r.get("miou")),
            ("flip", lambda r: (r.get("consistency") or {}).get("flip_rate"))]
    cols += [(k.upper().replace("VC", "VC_"), lambda r, k=k: (r.get("consistency") or {}).get(k)) for k in vc_keys]
    cols += [("stream mIoU", lambda r: (r.get("streaming") or {}).get("stream_miou"))] if stream else []
    caption = ("flip: flip rate (lower is steadier); VC_n: share of n-scan windows a label stays constant (higher is "
               "steadier)" + ("; stream mIoU: streaming mIoU" if stream else ""))
    table = Table(title=f"Temporal consistency (%): segmenter {seg_title(rows_in)}", caption=caption + ".")
    table.add_column("Seq.")
    table.add_column("fuser")
    for name, _ in cols:
        table.add_column(name, justify="right")
    for i, s in enumerate(seqs):
        if i:
            table.add_section()
        for f in fusers:
            r = by.get((s, f))
            if r is None:
                continue
            table.add_row(s if f == fusers[0] else "", f, *[pct(get(r)) for _, get in cols])
    return table
