"""The machine a timing or a score was taken on, and one line that names it in the docs."""
from __future__ import annotations

import os
import platform
from contextlib import suppress
from typing import Any

from dtsbench.runtime.threads import usable_cores


def cpu_model_and_flags() -> tuple[str, set[str]]:
    """The first core's model name and CPU flags from /proc/cpuinfo (else ``platform``'s, no flags)."""
    model = platform.processor() or platform.machine()
    flags: set[str] = set()
    with suppress(OSError), open("/proc/cpuinfo") as fh:
        for line in fh:   # the first core's lines: its model name comes before its flags
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                break
    return model, flags


def machine() -> dict[str, Any]:
    """The machine a timing was taken on: CPU model, cores, load averages now."""
    model, flags = cpu_model_and_flags()
    # the widest x86 vector unit: oneDNN picks DBLiDARNet's convolution kernels by it, so machines
    # with the same core count can time it several-fold apart; a timing says which it had
    vector = next((f for f in ("amx_tile", "avx512f", "avx2", "avx") if f in flags), None)
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {"host": platform.node(), "cpu": model, "vector": vector, "cpus": os.cpu_count(),
            "usable_cores": usable_cores(), "load_1_5_15": load}


def describe_machine(m: dict[str, Any] | None, load: float | None = None, when: str = "before") -> str:
    """One line for a machine record (``machine()``'s keys, or older records' ``cores``, ``load_1min``):
    ``"vm, AMD EPYC (AVX2), 2 CPUs, load 0.7 before"``; ``load`` overrides the record's own."""
    if not isinstance(m, dict) or not m:
        return "machine and load not recorded"
    out = ", ".join(str(m[k]) for k in ("node", "host", "cpu") if m.get(k))
    if m.get("vector"):
        out += f" ({m['vector'].upper()})"
    cores = m.get("cpus", m.get("cores"))
    if cores:
        out += f", {cores} CPUs"
    if load is None:
        load = m.get("load_1min", (m.get("load_1_5_15") or [None])[0])
    if load is not None:
        out += f", load {load:.1f} {when}"
    return out.lstrip(", ")
