"""The training loop (``train``) and a data set opened, projected and trained on (``train_on_dataset``).

Validation is pixel IoU over the held-out frames after every epoch, scored as the mean over the
class set's ``scored_classes``. The working checkpoint holds everything a resume needs to continue
bit for bit (optimiser, every random stream, the epoch's order, every step's loss).
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from dtsbench.errors import DtsbenchError, OutputError
from dtsbench.labels import OBJECTS, ClassSet
from dtsbench.runtime.atomic import sha256
from dtsbench.training.config import TrainConfig, check
from dtsbench.training.data import (Batcher, Examples, benchmark_val_examples, class_frequencies, concat_examples,
                                    example_logits, load_dataset_examples, load_pseudo_examples, normalisation)
from dtsbench.training.losses import class_weights, conv_weight_l2, distill_loss


def load_anchor(path, view, nc: int, norm: dict, device):
    """The frozen network of ``TrainConfig.distill`` and the per-channel map from the student's
    normalised input to its own: (model, scale, shift), input_anchor = input * scale + shift."""
    import torch
    from dtsbench.segmenters.dblidarnet import checkpoint as ckpt
    state = ckpt.load(path)
    ckpt.check_compatible(state, path, view=view, num_classes=nc)
    model = ckpt.build_model(state, path).float().eval().to(device).requires_grad_(False)
    ms, ss = np.asarray(norm["mean"], np.float64), np.asarray(norm["std"], np.float64)
    ma, sa = np.asarray(state["norm"]["mean"], np.float64), np.asarray(state["norm"]["std"], np.float64)
    scale = torch.tensor(ss / sa, dtype=torch.float32, device=device).view(1, -1, 1, 1)
    shift = torch.tensor((ms - ma) / sa, dtype=torch.float32, device=device).view(1, -1, 1, 1)
    return model, scale, shift


def write_checkpoint(path: Path, model, **kw) -> None:
    """``checkpoint.save``, atomically; a write the system refuses (a full disk, no permission)
    is one OutputError line, and the file that was at ``path`` stays as it was."""
    import shutil
    from dtsbench.segmenters.dblidarnet import checkpoint as ckpt
    try:
        ckpt.save(path, model, **kw)
        return
    except OutputError as exc:   # the atomic writer's own line: say what happened to the old file
        reason = str(exc).split("cannot be written: ", 1)[-1]
    except OSError as exc:
        reason = exc.strerror or str(exc) or type(exc).__name__
    except RuntimeError as exc:   # torch's own file writer reports a failed write so
        try:
            free = f", {shutil.disk_usage(Path(path).parent).free / 1e6:.0f} MB free there"
        except OSError:
            free = ""
        reason = f"torch's writer failed ({(str(exc).strip().splitlines() or ['?'])[0][:80]}){free}"
    kept = "the checkpoint that was there is kept" if Path(path).is_file() else "nothing was written"
    raise OutputError(path, f"cannot be written: {reason}; {kept}")


def random_states(rng: np.random.Generator, cuda: bool) -> dict:
    """Every random stream a step draws from: the data's numpy Generator, torch's CPU generator
    (dropout), each CUDA device's where the run is on CUDA, Python's ``random``."""
    import random
    import torch
    st = rng.bit_generator.state
    return {"rng": {"bit_generator": st["bit_generator"], "state": {k: str(v) for k, v in st["state"].items()},
                    "has_uint32": int(st["has_uint32"]), "uinteger": int(st["uinteger"])},
            "torch_rng": torch.get_rng_state(), "python_rng": random.getstate(),
            **({"cuda_rng": torch.cuda.get_rng_state_all()} if cuda else {})}


def set_random_states(rng: np.random.Generator, prog: dict) -> None:
    """Restore what ``random_states`` saved (the entries present)."""
    import random
    import torch
    if "rng" in prog:
        rng.bit_generator.state = {**prog["rng"], "state": {k: int(v) for k, v in prog["rng"]["state"].items()}}
    if "torch_rng" in prog:
        torch.set_rng_state(prog["torch_rng"])
    if "python_rng" in prog:
        v, internal, gauss = prog["python_rng"]
        random.setstate((v, tuple(internal), gauss))
    if "cuda_rng" in prog and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(prog["cuda_rng"])


def train(train_ex: Examples, val_ex: Examples, classes: ClassSet, cfg: TrainConfig, out: Path, *,
          best_out: Path | None = None, resume: Path | None = None, data_record: dict | None = None,
          progress: bool = False, log: Callable[[str], None] = print,
          pseudo_ex: Examples | None = None, pseudo_val: Examples | None = None) -> dict:
    """Train a DBLiDARNet; returns the final meta record. ``out``: the working checkpoint (float32 +
    optimiser state), written every ``checkpoint_every`` steps and at every validation; ``resume``
    reads it, or with finished weights (no optimiser state) and a ``cfg.teacher`` starts a
    fine-tuning run from them (``init_from``). ``best_out``: a half-precision copy of the
    best-validating model. ``pseudo_ex``: teacher-labelled examples, a share ``cfg.real_share`` of
    every epoch's items; ``pseudo_val``: held-out ones, validated beside ``val_ex`` (best: the best
    mean of the two mIoUs). A non-finite loss stops the run before that update (one DtsbenchError line).
    """
    import torch
    from tqdm import tqdm
    from dtsbench.metrics.confusion import ConfusionMatrix, scored_classes
    from dtsbench.projection import get_view
    from dtsbench.segmenters.dblidarnet import checkpoint as ckpt
    from dtsbench.segmenters.dblidarnet.net import PRESETS, DBLiDARNet
    from dtsbench.training.distributed import DistContext
    check(cfg)
    if len(train_ex) == 0:
        raise DtsbenchError("no training frames")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    dist_ctx = DistContext.from_env(cfg.device)   # under torchrun: one of WORLD_SIZE processes
    if not dist_ctx.is_main:  # rank 0 logs and writes checkpoints
        log, progress = (lambda _m: None), False
    view = get_view(cfg.view)
    device = dist_ctx.device(torch.device(cfg.device or ("cuda" if torch.cuda.is_available() else "cpu")))
    nc = classes.num_classes
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    state = ckpt.load(resume) if resume is not None else None
    if state is not None:
        ckpt.check_compatible(state, resume, view=view, num_classes=nc)
    old = state.get("meta", {}) if state is not None else {}
    norm = state["norm"] if state is not None and "norm" in state else normalisation(train_ex.images)
    freq = class_frequencies(train_ex.labels, nc)
    weights = (np.asarray(old["class_weights"], np.float64) if "class_weights" in old
               else class_weights(cfg.class_weights, freq))
    model = (ckpt.build_model(state, resume).train() if state is not None
             else DBLiDARNet(5, nc, replace(PRESETS[cfg.preset], dropout=cfg.dropout)))
    model = model.to(device).to(memory_format=torch.channels_last)
    net = dist_ctx.wrap(model)  # model itself, or its DDP wrapper (global BatchNorm)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)

    def set_lr(lr: float) -> None:
        for g in opt.param_groups:
            g["lr"] = lr
    step, epoch = 0, 0
    best: float | None = None    # the best validation score so far; None: no validation yet
    history: list[dict] = []
    losses: list[float] = []     # every step's loss (the global batch's), kept in the working checkpoint
    prog: dict = {}              # the resumed run's progress record
    init_from: dict | None = None
    if state is not None and ("optimizer" in state or cfg.teacher is None):
        if "optimizer" in state:
            opt.load_state_dict(state["optimizer"])
            set_lr(cfg.lr)
        prog = state.get("progress", {})
        step, epoch = int(prog.get("step", 0)), int(prog.get("epoch", 0))
        history = list(old.get("history", []))
        best = None if old.get("best_val_miou") is None or old["best_val_miou"] < 0 else float(old["best_val_miou"])
        losses = [float(x) for x in prog.get("losses", [])]
        log(f"resumed from {resume} at step {step}, epoch {epoch}"
            + ("" if "optimizer" in state else " (no optimiser state: Adam restarts)"))
    elif state is not None:   # fine-tuning finished weights on new data: a new run from step 0
        log(f"fine-tuning {resume} (a new run; the checkpoint is recorded as 'init_from')")
        init_from = {"path": str(resume), "sha256": sha256(resume), "best_val_miou": old.get("best_val_miou"),
                     "step": old.get("step")}
    # Polyak averaging: the moving average of the weights (BatchNorm statistics included) is
    # what is validated and kept as the best model
    ema = None
    if cfg.weight_ema > 0:
        import copy
        ema = copy.deepcopy(model).eval().requires_grad_(False)
        if state is not None and "ema_state_dict" in state and init_from is None:
            ema.load_state_dict(state["ema_state_dict"])
    scored_model = ema if ema is not None else model
    w_t = torch.tensor(weights, dtype=torch.float32, device=device)
    anchor = load_anchor(Path(cfg.distill), view, nc, norm, device) if cfg.distill else None
    batcher = Batcher(train_ex, norm, cfg, rng, pseudo=pseudo_ex)
    steps_per_epoch = math.ceil((len(train_ex) + batcher.n_pseudo) / cfg.batch_size)
    t0 = time.monotonic()
    # every call of train() on this checkpoint (a resumed run may change the budget options)
    runs = [*old.get("runs", []), {"start_step": step, "train_config": asdict(cfg)}]
    meta_base = {**({"init_from": init_from} if init_from else {}), "runs": runs, "train_config": asdict(cfg),
                 "data": data_record or {}, "class_names": list(classes.names), "class_frequencies": freq.tolist(),
                 "class_weights": [float(x) for x in weights],
                 "recipe": "weighted softmax CE; L2 %.1e*sum(w^2)/2 over conv weights; Adam lr %.1e; batch %d"
                           % (cfg.l2, cfg.lr, cfg.batch_size), "torch": str(torch.__version__)}

    def meta() -> dict:
        return {**meta_base, "history": history, "best_val_miou": best, "step": step, "epoch": epoch,
                "steps_per_epoch": steps_per_epoch}
    saved_at = None   # the step of this run's last working checkpoint
    order: np.ndarray | None = None   # the order of items of the epoch ``order_of``
    order_of = epoch

    def save_working():
        nonlocal saved_at
        if not dist_ctx.is_main:
            return
        write_checkpoint(out, model, classes=classes, view=view, norm=norm, meta=meta(), optimizer=opt.state_dict(),
                         progress={"step": step, "epoch": epoch, **random_states(rng, device.type == "cuda"),
                                   **({} if order is None else {"order": torch.from_numpy(order.astype(np.int64)),
                                                                "order_epoch": order_of}),
                                   "running": running, "lr_dropped": dropped, "losses": list(losses)},
                         extra=None if ema is None else {"ema_state_dict": {
                             k: v.detach().cpu().clone() for k, v in ema.state_dict().items()}})
        saved_at = step

    def not_finite(value: float) -> DtsbenchError:
        kept = (f"{out} keeps step {saved_at}" if saved_at is not None
                else f"{out} is as it was" if Path(out).is_file() else f"nothing was written to {out}")
        return DtsbenchError(f"step {step + 1}: the training loss is {value} (not finite), so training stopped "
                             f"before that update; {kept} (causes: a learning rate too high for the data, NaN or "
                             "inf weights in the resumed checkpoint)")
    scored = scored_classes(classes)

    def validate() -> dict:
        """The validation record; per-class IoU and the mean over the scored classes present."""
        nonlocal best
        rec: dict = {"epoch": epoch, "step": step, "minutes": round((time.monotonic() - t0) / 60, 2)}
        scores = []
        for key, ex in (("val", val_ex), ("val_pseudo", pseudo_val)):
            if ex is None or not len(ex):
                continue
            cm = ConfusionMatrix(nc)
            for logits, lab in example_logits(scored_model, ex, norm, device):
                cm.update(lab, logits.argmax(1))
            iou, miou = cm.compute(), cm.miou(scored)
            rec[f"{key}_iou"] = {n: None if np.isnan(v) else round(float(v), 4) for n, v in zip(classes.names, iou)}
            rec[f"{key}_miou"] = None if math.isnan(miou) else round(miou, 4)
            if not math.isnan(miou):
                scores.append(miou)
        if scores and (best is None or float(np.mean(scores)) > best):
            best = float(np.mean(scores))
            rec["best"] = True
        return rec

    limit_steps = cfg.steps if cfg.steps is not None else cfg.epochs * steps_per_epoch
    dropped = False
    if state is not None and cfg.lr_drop_at is not None and init_from is None:
        # a resumed run keeps its drop; a fine-tuning run starts at the full learning rate
        dropped = bool(prog.get("lr_dropped", old.get("lr_dropped", False)))
        if dropped:
            set_lr(cfg.lr * cfg.lr_drop_factor)

    def checkpoint_and_validate(partial: bool) -> None:
        rec = {**validate(), "train_loss": None if running is None else round(running, 4),
               **({"partial_epoch": True} if partial else {})}
        history.append(rec)
        meta_base["lr_dropped"] = dropped
        log(f"epoch {epoch} step {step}: loss {rec['train_loss']} val IoU {rec.get('val_iou')}"
            + (f" pseudo-label agreement {rec['val_pseudo_iou']}" if "val_pseudo_iou" in rec else ""))
        save_working()
        if rec.get("best"):
            save_best()

    def save_best() -> None:
        if best_out is not None and dist_ctx.is_main:
            write_checkpoint(best_out, scored_model, classes=classes, view=view, norm=norm, meta=meta(), half=True)
    stop_reason = "epochs done"
    bar = tqdm(total=limit_steps, initial=min(step, limit_steps), desc="training", unit="step",
               disable=not progress, dynamic_ncols=True)
    model.train()
    running = prog.get("running")
    # a run resumed mid-epoch goes on with that epoch's order; every stream continues where it was
    mid_epoch = prog.get("order_epoch") == epoch and step > epoch * steps_per_epoch and "order" in prog
    resumed_order = prog["order"].numpy() if mid_epoch else None
    set_random_states(rng, prog)
    try:
        while epoch < cfg.epochs and step < limit_steps:
            order, resumed_order = (batcher.epoch_order() if resumed_order is None else resumed_order), None
            order_of = epoch
            # on resume mid-epoch, skip the batches this epoch already did
            start = max(step - epoch * steps_per_epoch, 0) * cfg.batch_size
            for b in range(start, len(order), cfg.batch_size):
                if step >= limit_steps:
                    break
                idx = order[b:b + cfg.batch_size]
                img, lab = map(dist_ctx.shard, batcher.batch(idx))  # all of it in a plain run
                x = torch.from_numpy(img).permute(0, 3, 1, 2).to(device).contiguous(memory_format=torch.channels_last)
                y = torch.from_numpy(lab.astype(np.int64)).to(device)
                logits = net(x)
                loss, lv = dist_ctx.weighted_loss(logits, y, w_t)  # lv: the global batch's loss
                if anchor is not None:   # simulated items only: the anchor never saw real scans
                    sim = torch.from_numpy(dist_ctx.shard(idx) < len(train_ex)).to(device)
                    with torch.no_grad():
                        a_logits = anchor[0](x * anchor[1] + anchor[2])
                    loss = loss + cfg.distill_weight * distill_loss(logits, a_logits, (y >= 0) & sim.view(-1, 1, 1))
                total = loss + cfg.l2 * conv_weight_l2(model)
                if not dist_ctx.all_ranks(bool(torch.isfinite(total.detach()))):
                    raise not_finite(float(total.detach()))
                opt.zero_grad(set_to_none=True)
                total.backward()
                opt.step()
                if ema is not None:
                    with torch.no_grad():
                        for e, v in zip(ema.state_dict().values(), model.state_dict().values()):
                            if e.is_floating_point():
                                e.mul_(cfg.weight_ema).add_(v, alpha=1.0 - cfg.weight_ema)
                            else:
                                e.copy_(v)
                step += 1
                losses.append(lv)
                running = lv if running is None else 0.95 * running + 0.05 * lv
                bar.update(1)
                bar.set_postfix(loss=f"{running:.3f}", epoch=epoch)
                minutes = (time.monotonic() - t0) / 60
                fraction = max(step / max(limit_steps, 1), minutes / cfg.max_minutes if cfg.max_minutes else 0.0)
                if cfg.lr_drop_at is not None and not dropped and fraction >= cfg.lr_drop_at:
                    set_lr(cfg.lr * cfg.lr_drop_factor)
                    dropped = True
                    log(f"step {step}: learning rate dropped to {cfg.lr * cfg.lr_drop_factor:g}")
                if cfg.val_every and step % cfg.val_every == 0 and step % steps_per_epoch != 0:
                    checkpoint_and_validate(partial=True)
                elif cfg.checkpoint_every and step % cfg.checkpoint_every == 0:
                    save_working()
                if cfg.max_minutes is not None and (time.monotonic() - t0) / 60 >= cfg.max_minutes:
                    stop_reason = "time limit"
                    break
            else:
                epoch += 1
                checkpoint_and_validate(partial=False)
                continue
            break   # the step or the time limit
        if step >= limit_steps and stop_reason != "time limit":
            stop_reason = "step limit" if cfg.steps is not None else "epochs done"
    finally:
        bar.close()
    # a final validation when stopping mid-epoch, so the last weights are scored too
    if not history or history[-1]["step"] != step:
        log(f"stopped ({stop_reason}) at step {step}")
        checkpoint_and_validate(partial=True)
    meta_base.update(stop_reason=stop_reason, minutes=round((time.monotonic() - t0) / 60, 2))
    save_working()
    if best_out is not None and not Path(best_out).exists():
        save_best()
    dist_ctx.close()
    return meta()


def train_on_dataset(data: "str | os.PathLike[str] | Sequence[str | os.PathLike[str]]", cfg: TrainConfig,
                     out: Path, *, format: str | None = None, classes: str | None = None,
                     best_out: Path | None = None, resume: Path | None = None,
                     progress: bool = False, log: Callable[[str], None] = print,
                     record: "dict | Sequence[dict] | None" = None, unlabelled: Sequence = ()) -> dict:
    """Open one or several data sets, project their frames, and train; several are pooled (one
    class set). ``record``: one dict per data set (``"validation": "val"``: validate on that
    benchmark's own val split instead of a tail)."""
    from dtsbench.datasets.base import open_dataset
    from dtsbench.projection import get_view
    check(cfg)
    datas = [data] if isinstance(data, (str, os.PathLike)) else list(data)
    records = [record or {}] if record is None or isinstance(record, dict) else list(record)
    records += [{}] * (len(datas) - len(records))
    view = get_view(cfg.view)
    trains, vals, recs, class_set = [], [], [], None
    for path, extra in zip(datas, records):
        ds = open_dataset(path, format=format, classes=classes)
        if class_set is not None and ds.classes.names != class_set.names:
            raise DtsbenchError(f"{path}: class set {ds.classes.name!r} differs from "
                                f"{class_set.name!r} of {datas[0]}; mixed data sets need one class set")
        class_set = ds.classes
        own_val = extra.get("validation") == "val"
        tr, va, rec = load_dataset_examples(ds, view, replace(cfg, val_fraction=0.0) if own_val else cfg,
                                            progress=progress)
        if own_val:
            va = benchmark_val_examples(extra["benchmark"], view, cfg.max_val_frames, split="val")
            rec["val_frames"] = len(va)
        tag = extra.get("benchmark") if len(datas) > 1 else None
        if tag:  # keep the origins of pooled data sets apart
            tr.origin = [(f"{tag}/{s}", i) for s, i in tr.origin]
            va.origin = [(f"{tag}/{s}", i) for s, i in va.origin]
        rec = {"path": str(path), "format": getattr(ds, "format", None), **extra, **rec}
        log(f"{rec['train_frames']} training frames from {len(rec['sequences'])} sequences of {path}, "
            f"{rec['val_frames']} validation frames from the {extra['benchmark']} val split" if own_val else
            f"{rec['train_frames']} training and {rec['val_frames']} validation frames "
            f"from {len(rec['sequences'])} sequences of {path}")
        trains.append(tr)
        vals.append(va)
        recs.append(rec)
    rec = recs[0] if len(recs) == 1 else {
        "datasets": recs, **{k: sum(r[k] for r in recs) for k in ("train_frames", "val_frames", "frames_available")},
        "sequences": [f"{r.get('benchmark', i)}/{q}" for i, r in enumerate(recs) for q in r["sequences"]],
        "path": ", ".join(r["path"] for r in recs),
        "benchmark": "+".join(str(r.get("benchmark", r["path"])) for r in recs), "split": recs[0].get("split")}
    train_ex, val_ex = concat_examples(trains), concat_examples(vals) if any(len(v) for v in vals) else vals[0]
    pseudo_ex = pseudo_val = None
    if unlabelled:
        pseudo_ex, pseudo_val, rec["unlabelled"] = load_pseudo_examples(
            unlabelled, view, cfg, progress=progress, log=log)
        if class_set.names != OBJECTS.names:
            raise DtsbenchError(f"{datas[0]}: pseudo-labels are in the objects class set, the training data "
                                f"is in {class_set.name!r}")
    return train(train_ex, val_ex, class_set, cfg, out, best_out=best_out, resume=resume, data_record=rec,
                 progress=progress, log=log, pseudo_ex=pseudo_ex, pseudo_val=pseudo_val)
