"""``backend=auto``: DBLiDARNet's CPU backend chosen by measurement, once per machine (docs/segmenters.md,
"CPU backends"): the faster of ``fast`` and (with numba) ``fast-numba`` at the size the segmenter runs
on, said in one line and remembered in ``cache_file()`` under ``machine_key``.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Callable


def cache_file() -> Path:
    root = os.environ.get("DTSBENCH_CACHE_DIR")
    if root:
        return Path(root) / "backends.json"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "dtsbench" / "backends.json"


def machine_key(size: tuple[int, int]) -> str:
    import torch
    from dtsbench.runtime.machine import machine
    m = machine()
    return (f"{m['cpu']} | {m['usable_cores']} cores | torch {torch.__version__} | "
            f"{torch.get_num_threads()} threads | {size[0]}x{size[1]}")


def _load(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


def choose(model, size: tuple[int, int], *, repeats: int = 3, log: Callable[[str], None] | None = None) -> str:
    """The fastest CPU backend for ``model`` at ``size`` (H, W) on this machine (remembered)."""
    from dtsbench.segmenters.dblidarnet.fast import FastDBLiDARNet
    from dtsbench.segmenters.dblidarnet.speed import compare_backends, default_runners
    say = log or (lambda m: print(m, file=sys.stderr, flush=True))
    path, key = cache_file(), machine_key(size)
    known = _load(path).get(key)
    if isinstance(known, dict) and known.get("backend") in ("plain", "fast", "fast-numba"):
        return known["backend"]
    try:
        runners = default_runners(model)
    except ImportError:        # no numba: the torch kernels only
        runners = {"fast": FastDBLiDARNet(model)}
    say(f"dtsbench: backend=auto: timing DBLiDARNet's CPU backends ({', '.join(runners)}) "
        f"at {size[0]}x{size[1]} once on this machine")
    rows = compare_backends(model, [size], repeats=repeats, runners=runners, time_plain=False)
    best = min(rows, key=lambda r: r["median_ms"])
    say("dtsbench: backend=auto: " + ", ".join(f"{r['runner']} {r['median_ms']:.0f} ms" for r in rows)
        + f": {best['runner']} (remembered in {path})")
    data = _load(path)
    from datetime import datetime, timezone
    data[key] = {"backend": best["runner"], "median_ms": {r["runner"]: round(r["median_ms"], 2) for r in rows},
                 "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                 "load_1_5_15": [round(x, 2) for x in os.getloadavg()]}
    try:
        from dtsbench.runtime.atomic import atomic_write_text
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, json.dumps(data, indent=1) + "\n")
    except OSError as exc:  # a read-only home: choose again next time
        say(f"dtsbench: warning: backend=auto: cannot remember the choice in {path}: {exc.strerror or exc}")
    return best["runner"]
