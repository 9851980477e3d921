"""Write a model card (baselines/weights/MODEL_CARD.md) from a checkpoint's own record.

    python scripts/model_card.py [--weights baselines/weights/dblidarnet-sim-v2-real-kitti-tracking.pt]
                                 [--working RUN.resume.pt] [--table] [--notes FILE] [--out FILE]

Everything in the card is read from the checkpoint (its meta: data, frames, recipe, validation
history) or measured from the file (sha256, size, parameter count); ``--table`` adds the table of
the shipped weights, the simulator-only weights and the projection baseline on every data set
(the ``weights_table`` numbers block, written by ``scripts/docs_numbers.py`` from
``baselines/results/``); ``--notes FILE`` appends hand-written notes (lineage, caveats). Paths
are shown relative to the repository (or its folder), never as this machine's. Written atomically.
"""
from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT = REPO / "baselines" / "weights" / "dblidarnet-sim-v2-real-kitti-tracking.pt"


def shown(path: str) -> str:
    """``path`` as the card prints it: relative to the repository or the folder that holds it
    (``../shared/data/...``), else its name."""
    p = Path(path)
    for base, prefix in ((REPO, ""), (REPO.parent, "../")):
        try:
            return prefix + str(p.resolve().relative_to(base.resolve()))
        except ValueError:
            pass
    return p.name


def fmt_iou(d: dict | None) -> str:
    if not d:
        return "-"
    return " / ".join(f"{k} {'-' if v is None else f'{100 * v:.1f}'}" for k, v in d.items())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", type=Path, default=DEFAULT)
    ap.add_argument("--working", type=Path, default=None,
                    help="the run's working checkpoint, for the full history (default: <weights>.resume.pt)")
    ap.add_argument("--notes", type=Path, default=None)
    ap.add_argument("--table", action="store_true",
                    help="append the table of the weights and the baseline on every data set (scripts/docs_numbers.py)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()

    from dtsbench.runtime.atomic import sha256
    from dtsbench.segmenters.dblidarnet import checkpoint as ckpt
    from dtsbench.segmenters.dblidarnet.segmenter import DEFAULT_WEIGHTS, SIM_ONLY_WEIGHTS
    from dtsbench.segmenters.dblidarnet.net import count_parameters

    def rel(p: Path) -> str:
        try:
            return str(p.resolve().relative_to(REPO))
        except ValueError:
            return str(p)

    obj = ckpt.load(args.weights)
    model = ckpt.build_model(obj, args.weights)
    meta = obj["meta"]
    working = args.working or args.weights.with_suffix(".resume.pt")
    history = meta.get("history", [])
    wmeta = meta
    if working.exists():
        wmeta = ckpt.load(working)["meta"]
        history = wmeta.get("history", history)
    # "minutes" restart at 0 in every resumed run: make them cumulative
    offset, last, total = 0.0, 0.0, []
    for h in history:
        m = float(h.get("minutes") or 0.0)
        if m < last:
            offset += last
        last = m
        total.append(round(offset + m, 1))
    runs = wmeta.get("runs", [])
    cfg = meta.get("train_config", {})
    data = meta.get("data", {})
    def score(h):   # the rule train() chose by: the mean of the validations it ran
        vals = [h[k] for k in ("val_miou", "val_pseudo_miou") if h.get(k) is not None]
        return sum(vals) / len(vals)

    best = max((h for h in meta.get("history", []) if h.get("val_miou") is not None), key=score, default=None)
    v = obj["view"]
    unl = data.get("unlabelled") or {}
    if data.get("datasets"):  # several data sets pooled (--benchmark A --benchmark B)
        parts = data["datasets"]
        data = {**data, "frames_available": data.get("frames_available")
                or sum(d.get("frames_available", 0) for d in parts),
                "sequences": data.get("sequences") or [q for d in parts for q in d.get("sequences", [])],
                "path": data.get("path") or ", ".join(shown(d["path"]) for d in parts if d.get("path"))}
    init = meta.get("init_from") or {}
    lines = [
        ("# DBLiDARNet, the shipped weights (model card)" if args.weights.name == DEFAULT_WEIGHTS
         else f"# DBLiDARNet, `{args.weights.name}` (model card; the simulator-only weights, not the default)"
         if args.weights.name == SIM_ONLY_WEIGHTS
         else f"# DBLiDARNet, `{args.weights.name}` (model card; not the default)"),
        "",
        f"- File: `{args.weights.name}`, {args.weights.stat().st_size / 1e6:.2f} MB "
        f"(float16 tensors), sha256 `{sha256(args.weights)}`",
        f"- Network: DBLiDARNet preset `{cfg.get('preset', 'dblidarnet')}`, "
        f"{count_parameters(model):,} parameters, {obj['config']['in_channels']} input channels "
        f"(x, y, z, intensity, range), classes {', '.join(obj['classes']['names'])}",
        f"- View: `{v['name']}` {v['height']}x{v['width']}, vertical {v['fov_up_deg']} / "
        f"{v['fov_down_deg']} deg, horizontal {v['hfov_deg']} deg centred on +x",
        f"- Input normalisation (per channel, over filled pixels of the training frames): "
        f"mean {[round(x, 3) for x in obj['norm']['mean']]}, std {[round(x, 3) for x in obj['norm']['std']]}",
        f"- Data: " + (f"benchmark `{data['benchmark']}` split `{data.get('split', '?')}`" if data.get("benchmark")
                       else f"`{shown(data.get('path', '?'))}`") + f"; {data.get('frames_available', '?')} labelled frames in "
        f"{len(data.get('sequences', []))} sequences; {data.get('train_frames', '?')} used for "
        f"training, " + (f"{data.get('val_frames', '?')} frames of the benchmark's val split for validation "
                         f"(streets of their own, thinned to at most {cfg.get('max_val_frames', '?')})"
                         if data.get("validation") == "val" else
                         f"{data.get('val_frames', '?')} held out for validation (the last "
                         f"{cfg.get('val_fraction', '?')} of each sequence, thinned to at most "
                         f"{cfg.get('max_val_frames', '?')})") + ". The test split was never read.",
        *([f"- Real scans, unlabelled: {', '.join(f'`{shown(x)}`' for x in unl.get('paths', []))}; the teacher "
           f"`{unl.get('teacher')}` (training-free projection baseline + Bayes filter over time) labelled "
           f"the {unl.get('scans')} scans without ground truth ({unl.get('held_out_scans')} more held out to "
           f"validate agreement with it), each projected at {unl.get('yaw_views')} yaw angles "
           f"({unl.get('images')} images), a share {cfg.get('real_share')} of every epoch; pseudo-label "
           f"pixel shares {unl.get('pixel_share_by_class')}. Frames with ground truth were never fitted "
           f"and never chose the checkpoint."] if unl else []),
        *([f"- Fine-tuned from `{Path(init.get('path', '')).name}` (sha256 `{init.get('sha256')}`, its step "
           f"{init.get('step')}); the lineage is in the notes below."] if init else []),
        f"- Training: {wmeta.get('step', '?')} steps of batch {cfg.get('batch_size', '?')} "
        f"({wmeta.get('epoch', '?')} full epochs of {wmeta.get('steps_per_epoch', '?')} steps) in "
        f"about {total[-1] if total else '?'} min on the CPU (torch {meta.get('torch', '?')}, "
        f"{cfg.get('threads', '?')} thread(s), {len(runs) or 1} resumed run(s) recorded); this "
        f"file is the best validation point, step {best['step'] if best else '?'} "
        f"(validation mean IoU over car / pedestrian / cyclist).",
        *([f"- Calibrated after training: per-class logit offsets "
           f"{' / '.join(f'{n} {b:+.1f}' for n, b in zip(obj['classes']['names'][1:], c['offsets'][1:]))} "
           f"added to the classifier's bias, fitted on {c.get('frames', '?')} {c.get('benchmark', '?')} "
           f"validation frames ({c.get('split', '?')}; mIoU {c.get('val_miou_before', '?')} -> "
           f"{c.get('val_miou_after', '?')}; `dtsbench calibrate`, `dtsbench.training.calibration`)."
           for c in meta.get("calibrations", [])]),
        f"- Recipe: {meta.get('recipe', '')}; class weights "
        f"{[round(w, 2) for w in meta.get('class_weights', [])]} ({cfg.get('class_weights')}) from "
        f"training-pixel frequencies {[round(f, 4) for f in meta.get('class_frequencies', [])]}; "
        f"dropout {cfg.get('dropout')}; random {cfg.get('crop_width')}-column crops "
        f"(object-centred with probability {cfg.get('object_crop_prob')}), mirroring "
        f"{'on' if cfg.get('flip') else 'off'}; learning rate x{cfg.get('lr_drop_factor')} after "
        f"{cfg.get('lr_drop_at')} of the run; seed {cfg.get('seed')}.",
        "",
        "## Validation (pixel IoU %, intersections and unions summed over the held-out frames)",
        "",
        "| step | epoch | minutes | train loss | background | car | pedestrian | cyclist | mIoU (1..3) |"
        + (" real agreement: car | cyclist |" if unl else ""),
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|" + ("---:|---:|" if unl else ""),
    ]
    for h, tm in zip(history, total):
        iou = h.get("val_iou") or {}
        cells = [f"{100 * iou[n]:.1f}" if iou.get(n) is not None else "-" for n in obj["classes"]["names"]]
        mark = " (this file)" if best and h["step"] == best["step"] else ""
        extra = ""
        if unl:
            pa = h.get("val_pseudo_iou") or {}
            extra = "".join(f" {'-' if pa.get(n) is None else f'{100 * pa[n]:.1f}'} |" for n in ("car", "cyclist"))
        miou = "-" if h.get("val_miou") is None else f"{100 * h['val_miou']:.1f}"
        lines.append(f"| {h['step']}{mark} | {h['epoch']} | {tm} | {h.get('train_loss', '')} | "
                     + " | ".join(cells) + f" | {miou} |" + extra)
    if unl:
        lines += ["", "The best point is the best mean of the simulated validation mIoU and the "
                  "agreement (mIoU over the classes present) with the teacher on the held-out "
                  "unlabelled real scans."]
    dev = []
    if cfg.get("lr") != 1e-4:
        dev.append(f"Adam learning rate {cfg.get('lr'):g} (paper 1e-4): the CPU budget allows only "
                   f"{wmeta.get('step', '?')} steps, far fewer than a converged run")
    if cfg.get("lr_drop_at") is not None:
        dev.append(f"learning rate multiplied by {cfg.get('lr_drop_factor')} after "
                   f"{cfg.get('lr_drop_at')} of the run (the paper keeps it constant)")
    if cfg.get("crop_width"):
        dev.append(f"random {cfg.get('crop_width')}-column crops of the {v['width']}-column image "
                   f"(the network is fully convolutional; validation and inference use the whole "
                   f"image), a share {cfg.get('object_crop_prob')} of them centred on an object pixel")
    if cfg.get("flip"):
        dev.append("random left-right mirroring (columns reversed, y negated)")
    if cfg.get("class_weights") != "squeezeseg":
        dev.append(f"class weights {cfg.get('class_weights')} from this data's pixel frequencies "
                   "(the paper's [1, 4, 10, 20] were for the SqueezeSeg data)")
    if cfg.get("augment"):
        dev.append("sensor augmentation of every training image (ring and point drop-out, range noise, "
                   "intensity gain / gamma / noise, height shift: dtsbench.training.data.augment)")
    if unl:
        dev.append("fine-tuned on unlabelled real KITTI scans with a teacher's pseudo-labels beside the "
                   "simulated ground truth; never on real ground truth")
    else:
        dev.append("trained on simulated scans only; never on real KITTI")
    if cfg.get("weight_ema"):
        dev.append(f"the weights validated and kept are an exponential moving average (decay "
                   f"{cfg.get('weight_ema')}) of the trained ones, BatchNorm statistics included")
    if meta.get("calibrations"):
        dev.append("per-class logit offsets fitted on simulated validation frames after training "
                   "(the paper's network uses the trained bias as it is)")
    if cfg.get("real_masks"):
        dev.append(f"a share {cfg.get('real_masks')} of the simulated training images took the empty pixels of a "
                   "random unlabelled real projection (the real sensor's pattern of missing returns: "
                   "dtsbench.training.data.real_mask)")
    if cfg.get("distill"):
        dev.append(f"also fitted to the softmax of `{Path(cfg['distill']).name}` on the simulated items (KL term, "
                   f"weight {cfg.get('distill_weight')}; `distill`, Learning without Forgetting)")
    lines += ["", "## Deviations from the paper's recipe", ""] + [f"- {d}" for d in dev]
    lines += [
        "",
        "## Use",
        "",
        (f"`dtsbench evaluate --segmenter dblidarnet` loads `{args.weights.name}` by default; "
         "`--weights PATH` loads another checkpoint. " if args.weights.name == DEFAULT_WEIGHTS else
         f"Not the default: `dtsbench evaluate --segmenter dblidarnet --weights {rel(args.weights)}`. ")
        + "The network runs on its own front view where the "
        "data scores only the camera's field of view (KITTI tracking, SqueezeSeg). Elsewhere "
        "(SemanticKITTI, your own scans) it labels the whole turn on its own front view of the "
        "scan turned to 8 directions 45 degrees apart, averaging the two views that see each "
        "point, so that it only ever sees coordinates like those it was trained on "
        "(`coverage=full`; `--segmenter-opt sectors=4` halves the work). "
        "`--segmenter-opt coverage=view|full` forces one.",
    ]
    if args.table:
        import importlib.util

        spec = importlib.util.spec_from_file_location("docs_numbers", REPO / "scripts" / "docs_numbers.py")
        numbers = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(numbers)
        lines += ["", "## Simulated and real data: shipped weights, simulator-only weights, projection baseline",
                  "", "From the `results.json` files under `baselines/results/` (each a `dtsbench evaluate` run). "
                  "Real: the 3 labelled SemanticKITTI 00 frames in `../shared/data`, scored over all points (the "
                  "whole turn); no pedestrian is in them, so any pedestrian prediction is wrong.", "",
                  numbers.render("<!-- numbers:weights_table -->\n<!-- /numbers:weights_table -->").rstrip()]
    if args.notes and args.notes.exists():
        lines += ["", args.notes.read_text().rstrip()]
    text = "\n".join(lines) + "\n"
    out = args.out or args.weights.parent / "MODEL_CARD.md"
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=".card.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, 0o644)
    os.replace(tmp, out)
    print(text)


if __name__ == "__main__":
    main()
