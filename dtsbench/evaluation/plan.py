"""The execution plan: how an evaluation runs on this machine, from ``--workers`` and ``--ray-address``.

``plan`` turns the request, the machine and the run into a ``Plan``: ``serial``, ``threads`` or ``ray``.
Every plan gives the same records; what each does, and when ``auto`` picks which, is in ``docs/scaling.md``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

from dtsbench.errors import DtsbenchError
from dtsbench.runtime.threads import usable_cores

AUTO_MIN_SCANS = 100
"""``--workers auto`` starts Ray only for at least this many scans (and two sequences or more)."""


@dataclass(frozen=True)
class Plan:
    """How a run executes: ``mode`` "serial", "threads" or "ray"; ``workers`` scans segmented at once ("threads"),
    tasks at once ("ray"; None: the cluster's CPUs), 1 for "serial"; ``threads`` torch / numba threads a process
    (1, or None: the free cores re-read before every scan); ``address`` the Ray cluster to join (None: local)."""

    mode: str = "serial"
    workers: int | None = 1
    threads: int | None = 1
    address: str | None = None

    def describe(self) -> str:
        if self.mode == "serial":
            return "this process, one scan at a time" + (", one thread" if self.threads == 1 else ", the free cores")
        if self.mode == "threads":
            return f"this process, {self.workers} scans segmented at once, one thread each"
        where = f"the Ray cluster at {self.address}" if self.address else "a local Ray instance"
        return f"{self.workers or 'all'} single-threaded workers of {where}"


SERIAL = Plan()
"""One scan at a time on this thread, torch on one thread: ``--workers 1``."""


def parse_workers(value: "str | int | None") -> int | None:
    """``--workers``: a count >= 1 (None: 1), or ``auto`` (also spelt 0) -> None."""
    if value is None:
        return 1
    text = str(value).strip().lower()
    if text in ("auto", "0"):
        return None
    try:
        n = int(text)
    except ValueError:
        raise DtsbenchError(f"--workers {value!r}: give a number of workers or 'auto'") from None
    if n < 1:
        raise DtsbenchError(f"--workers {value!r}: give a number of workers >= 1, or 'auto'")
    return n


def ray_installed() -> bool:
    from importlib.util import find_spec
    return find_spec("ray") is not None


def plan(workers: int | None, address: str | None = None, *, scans: Mapping[str, int],
         stateless: bool, needs_latency: bool = False, in_process: bool = False,
         cores: int | None = None, have_ray: bool | None = None) -> Plan:
    """The plan for a run: ``workers`` the count asked for (None: auto), ``address`` a Ray cluster to join,
    ``scans`` per sequence, ``stateless`` (the segmenter may run on several scans at once), ``needs_latency``
    (a scorer reads each scan's measured latency: no ``threads`` plan), ``in_process`` (a Rerun recording)."""
    cores = usable_cores() if cores is None else int(cores)
    if address is not None or (workers is not None and workers > 1):
        if in_process:
            raise DtsbenchError("--rerun writes one recording in scan order in this process: "
                                "run it with --workers 1 or auto, without --ray-address")
        return Plan("ray", workers, 1, address)
    if workers == 1:
        return SERIAL
    ray = ray_installed() if have_ray is None else have_ray
    if (not in_process and ray and cores >= 2 and len(scans) >= 2
            and sum(scans.values()) >= AUTO_MIN_SCANS):
        return Plan("ray", min(cores, len(scans)), 1)
    if stateless and not needs_latency and cores >= 2:
        return Plan("threads", cores, 1)
    return Plan("serial", 1, None)
