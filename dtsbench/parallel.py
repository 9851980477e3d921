"""``dtsbench evaluate --workers N``: the sequences of an evaluation as Ray tasks.

Each (data set, sequence) is one Ray task that runs ``dtsbench.evaluate.run_sequence`` -- the
segmenter and every fuser, exactly as the serial loop does -- and returns the sequence's
matrices, counts, per-scan times and scorer results; ``dtsbench.evaluate.evaluate`` turns them
into records and writes ``results.json`` after each, whichever worker ran it, so resume works per
finished sequence as in a serial run and the final records are in the serial order.

- Local by default: ``ray.init(num_cpus=N)`` with N single-threaded workers (torch, numba and
  BLAS one thread each: N workers on N cores do not fight over them); ``ray_address`` ("auto" or
  "HOST:PORT") joins a running cluster instead, the data path and ``--out`` then being on a file
  system every node sees. ``--workers 1`` never gets here: no Ray process at all. The local
  instance's workers run at the caller's priority (Ray's default nices them by 15, which starves
  them beside any busy process), so ``nice dtsbench evaluate`` is what lowers them.
- One progress bar over every scan of every worker (a small counter actor the tasks add to).
- A task whose worker dies is retried once by Ray (``max_retries=1``); a second death stops the
  run with one line naming the sequence; an error inside a task (bad data, a faulty plugin) stops
  it at once with that error's own message, as in a serial run. Finished sequences stay written.

Every task builds the agent from the same recipe the driver used (segmenter and fuser specs and
options, the resolved data path); a worker keeps the agent it built for the next sequence of the
same run (``agent.reset()`` between sequences, as the serial loop does).

Optional dependency: ``pip install 'dtsbench[scale]'`` (ray).
"""
from __future__ import annotations

import hashlib
import os
import sys
import time
from typing import Any, Iterable, Iterator, Mapping

from dtsbench.errors import DtsbenchError
from dtsbench.threads import usable_cores  # noqa: F401  (re-exported)

THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
}
"""The environment of every worker: one thread for OpenMP (torch), MKL/OpenBLAS and numba."""


def parse_workers(value: "str | int | None") -> int | None:
    """``--workers``: a positive count, or ``auto`` (None: every usable core, or the cluster's CPUs)."""
    if value is None:
        return 1
    if isinstance(value, int):
        n = value
    else:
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


AUTO_MIN_SCANS = 100
"""``--workers auto`` starts Ray only for at least this many scans: a local Ray instance takes
about 6 s to start on the 2-core machine, the time of 20-30 scans."""


def plan_workers(workers: int | None, address: str | None, lengths: Mapping[str, int]) -> int | None:
    """The worker count to run: ``workers`` as asked, or for ``None`` (auto) one per usable core
    (at most one per sequence), where there are two sequences or more, at least
    ``AUTO_MIN_SCANS`` scans and Ray is installed; else 1 (this process). With ``address`` (a
    cluster to join) the count is what was asked (None: the cluster's CPUs)."""
    if workers is not None or address is not None:
        return workers
    n = min(usable_cores(), len(lengths))
    if n < 2 or sum(lengths.values()) < AUTO_MIN_SCANS:
        return 1
    from importlib.util import find_spec

    return n if find_spec("ray") is not None else 1


def _import_ray():
    try:
        import ray
    except ImportError:
        raise DtsbenchError("--workers > 1 and --ray-address run on Ray, which is not installed: "
                            "pip install 'dtsbench[scale]' (or pip install ray)") from None
    return ray


def single_thread() -> None:
    """This process runs torch, numba and BLAS on one thread (a worker's share: one core)."""
    for k, v in THREAD_ENV.items():
        os.environ.setdefault(k, v)
    from dtsbench import threads

    threads.set_cap(1, fixed=True)
    try:
        import torch

        torch.set_num_threads(1)
    except (ImportError, RuntimeError):
        pass
    numba = sys.modules.get("numba")
    if numba is not None:
        try:
            numba.set_num_threads(1)
        except (ValueError, RuntimeError):
            pass


class RayStartError(DtsbenchError):
    """Ray did not start (``local``: a local instance this process tried to start) or could not be joined."""

    def __init__(self, message: str, local: bool):
        super().__init__(message)
        self.local = local


class RaySession:
    """A Ray instance for one run: joins ``address`` ("auto", "HOST:PORT"), uses the one this
    process already has, else starts a local one with ``num_cpus`` single-threaded workers and
    stops it at the end."""

    def __init__(self, num_cpus: int | None = None, address: str | None = None):
        self.num_cpus = num_cpus
        self.address = address
        self.started = False

    def __enter__(self):
        ray = _import_ray()
        if ray.is_initialized():
            return ray
        import logging

        kwargs: dict[str, Any] = dict(
            include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR,
            configure_logging=True, runtime_env={"env_vars": dict(THREAD_ENV)},
        )
        try:
            if self.address:
                ray.init(address=self.address, **kwargs)
            else:
                n = self.num_cpus or usable_cores()
                print(f"dtsbench: starting a local Ray instance with {n} single-threaded workers", file=sys.stderr)
                # never a `ray start` cluster found by chance; workers at this process's priority:
                # Ray nices its workers by 15 by default, and beside any CPU-bound process at the
                # normal priority they then get a few per cent of a core (measured: 3-4 %)
                ray.init(address="local", num_cpus=n, _system_config={"worker_niceness": 0}, **kwargs)
        except Exception as exc:   # Ray's start-up timeout on a busy machine is a bare Exception
            where = f"the Ray cluster at {self.address}" if self.address else "a local Ray instance"
            try:   # what a half-started instance left behind
                ray.shutdown()
            except Exception:
                pass
            raise RayStartError(f"cannot start or join {where}: {_first_line(exc)}",
                                local=not self.address) from None
        self.started = True
        return ray

    def __exit__(self, *exc):
        if self.started:
            import ray

            ray.shutdown()
        return False


def cluster_cpus(ray) -> int:
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


# -- the worker side ----------------------------------------------------------------------------
_CACHE: dict[str, Any] = {}


def _recipe_state(blob: bytes):
    """(recipe, agent, dataset) of a pickled recipe, built once per worker process and run."""
    key = hashlib.sha256(blob).hexdigest()
    hit = _CACHE.get(key)
    if hit is None:
        from ray import cloudpickle

        from dtsbench.evaluate import open_agent

        recipe = cloudpickle.loads(blob)
        a = recipe["agent"]
        agent, dataset, _ = open_agent(a["segmenter"], a["fusers"], a["segmenter_opts"], a["fuser_opts"],
                                       weights=a["weights"], data=a["data"], classes=a["classes"],
                                       format=a["format"])
        _CACHE.clear()  # one run at a time per worker
        hit = _CACHE[key] = (recipe, agent, dataset)
    return hit


def run_sequence_task(blob: bytes, seq_id: str, counter=None):
    """One sequence in a worker: ``run_sequence`` on the recipe's agent; returns its results."""
    single_thread()
    from dtsbench.evaluate import run_sequence

    recipe, agent, dataset = _recipe_state(blob)

    class _Bar:  # scans done -> the driver's progress bar, at most ~5 messages a second
        pending, last = 0, 0.0

        def update(self, k):
            if counter is None:
                return
            self.pending += k
            now = time.monotonic()
            if now - self.last > 0.2:
                counter.add.remote(self.pending)
                self.pending, self.last = 0, now

        def flush(self):
            if counter is not None and self.pending:
                counter.add.remote(self.pending)
                self.pending = 0

    bar = _Bar()
    try:
        out = run_sequence(agent, dataset.sequence(seq_id), dataset.classes, max_frames=recipe["max_frames"],
                           scorers=recipe["scorers"], writers=recipe["writers"], bar=bar)
    except DtsbenchError as exc:
        # DataError / OutputError take (path, message) and do not unpickle from their args:
        # the driver gets the same one line as a plain DtsbenchError
        raise DtsbenchError(str(exc)) from None
    bar.flush()
    return out


class _Counter:
    """Scans finished by all workers since the driver last asked."""

    def __init__(self):
        self.n = 0

    def add(self, k: int) -> None:
        self.n += int(k)

    def take(self) -> int:
        n, self.n = self.n, 0
        return n


# -- the driver side ----------------------------------------------------------------------------
def _first_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text[:300] + ("..." if len(text) > 300 else "")


def run_sequences(recipe: Mapping[str, Any], todo: Iterable[str], *, workers: int | None,
                  address: str | None = None, bar=None) -> Iterator[tuple[str, tuple]]:
    """Yield ``(sequence id, run_sequence's result)`` for every sequence of ``todo`` as its task
    finishes, at most ``workers`` at once (None: the cluster's CPUs); ``bar`` (a tqdm) counts the
    scans of all workers. Raises DtsbenchError naming the sequence whose worker died twice, or the
    task's own DtsbenchError; the other tasks are cancelled."""
    todo = list(todo)
    if not todo:
        return
    with RaySession(num_cpus=workers, address=address) as ray:
        limit = workers or cluster_cpus(ray)
        blob = ray.cloudpickle.dumps(dict(recipe))
        blob_ref = ray.put(blob)
        counter = ray.remote(num_cpus=0)(_Counter).remote() if bar is not None else None
        task = ray.remote(num_cpus=1, max_retries=1, retry_exceptions=False)(run_sequence_task)
        queue = list(todo)
        running: dict[Any, str] = {}

        def submit():
            while queue and len(running) < limit:
                s = queue.pop(0)
                running[task.remote(blob_ref, s, counter)] = s

        def tick():
            if counter is not None:
                k = ray.get(counter.take.remote())
                if k:
                    bar.update(k)

        submit()
        try:
            while running:
                ready, _ = ray.wait(list(running), num_returns=1, timeout=0.5)
                tick()
                for ref in ready:
                    seq_id = running.pop(ref)
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayTaskError as exc:
                        cause = getattr(exc, "cause", None)
                        if isinstance(cause, BaseException):
                            raise cause from None
                        raise DtsbenchError(f"sequence {seq_id}: its task failed: {_first_line(exc)}") from None
                    except ray.exceptions.RayError as exc:
                        raise DtsbenchError(
                            f"sequence {seq_id}: its Ray worker died twice (retried once): "
                            f"{type(exc).__name__}: {_first_line(exc)}; finished sequences are kept") from None
                    submit()
                    yield seq_id, result
            tick()
        finally:
            for ref in running:
                try:
                    ray.cancel(ref, force=True)
                except Exception:  # already finished or gone
                    pass


def recipe_for(*, segmenter, fusers, segmenter_opts, fuser_opts, weights, source, classes, format,
               max_frames, scorers, writers) -> dict[str, Any]:
    """What a worker needs to run a sequence exactly as the driver's serial loop would."""
    return {
        "agent": dict(segmenter=segmenter, fusers=fusers, segmenter_opts=dict(segmenter_opts or {}),
                      fuser_opts=dict(fuser_opts or {}), weights=weights, data=source, classes=classes,
                      format=format),
        "max_frames": max_frames,
        "scorers": list(scorers),
        "writers": writers,
    }


# -- dtsbench bench --workers -------------------------------------------------------------------
def machine() -> dict[str, Any]:
    """The machine a timing was taken on: CPU model, cores, load averages now."""
    import platform

    model = platform.processor() or platform.machine()
    flags: set[str] = set()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:   # the first core's lines: its model name comes before its flags
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                elif line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    break
    except OSError:
        pass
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
    """One line for a machine record: ``"vm, AMD EPYC (AVX2), 2 CPUs, load 0.7 before"``.

    Reads ``machine()``'s keys and those of the records written before it was shared (``cores``,
    ``load_1min``); ``load`` overrides the record's one-minute load (a load taken earlier), and
    ``when`` says when the load was taken."""
    if not isinstance(m, dict) or not m:
        return "machine and load not recorded"
    parts = [str(m[k]) for k in ("node", "host", "cpu") if m.get(k)]
    out = ", ".join(parts)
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


def _warm_worker(hold_s: float) -> int:
    single_thread()
    import dtsbench.evaluate  # noqa: F401  (and torch, numpy, the plugins' registry)
    import torch  # noqa: F401

    time.sleep(hold_s)  # held a while, so that each warm-up task lands on a worker of its own
    return os.getpid()


def bench_workers(counts: Iterable[int], *, progress: bool = False, **evaluate_kwargs) -> dict[str, Any]:
    """Scans/s of the same evaluation with each worker count, side by side in one run.

    Every count runs ``evaluate(..., workers=n)`` on the same sequences (1: this process, no Ray;
    more: a local Ray instance started before the clock starts, its start-up reported apart);
    scans/s = scans of the run / its wall-clock seconds (worker start-up, model loading and
    every fuser included; one untimed scan in this process first warms the data and the kernels'
    cache). ``scaling`` is each count's scans/s over the first count's;
    ``identical`` tells whether every count gave the same records (timings aside).
    """
    from datetime import datetime, timezone

    from dtsbench.evaluate import evaluate

    counts = [int(c) for c in counts]
    if not counts or min(counts) < 1:
        raise DtsbenchError("--workers: give worker counts >= 1, e.g. 1,2")
    drop = {"timings_ms", "timings_mean_ms", "scans_per_s"}
    rows, first, identical = [], None, True
    before = machine()
    import torch  # noqa: F401  (imported before the clock, as the workers have it)

    # untimed: one scan in this process first, so that no count pays for the first read of the
    # data, a generated benchmark or compiling kernels
    evaluate(workers=1, progress=False, figure=False, **{**evaluate_kwargs, "max_frames": 1})

    for n in counts:
        start_s = None
        session = None
        if n > 1:
            t0 = time.perf_counter()
            session = RaySession(num_cpus=n)
            ray = session.__enter__()
            # every worker process started and has imported torch and dtsbench, as this one has
            warm = ray.remote(num_cpus=1)(_warm_worker)
            ray.get([warm.remote(0.5) for _ in range(n)])
            start_s = time.perf_counter() - t0
        try:
            t0 = time.perf_counter()
            records = evaluate(workers=n, progress=progress, figure=False, **evaluate_kwargs)
            wall = time.perf_counter() - t0
        finally:
            if session is not None:
                session.__exit__(None, None, None)
        totals = [r for r in records if r["sequence"] == "total"]
        scans = int(totals[0]["scans"]) if totals else 0
        stripped = [{k: v for k, v in r.items() if k not in drop} for r in records]
        if first is None:
            first = stripped
        elif stripped != first:
            identical = False
        rows.append({"workers": n, "scans": scans, "wall_s": round(wall, 3),
                     "scans_per_s": scans / wall if wall > 0 else None,
                     "ray_start_s": None if start_s is None else round(start_s, 3),
                     "miou": {r["fuser"]: r["miou"] for r in totals}})
    base = rows[0]["scans_per_s"]
    for r in rows:
        r["scaling"] = (r["scans_per_s"] / base) if base and r["scans_per_s"] else None
    return {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "machine_before": before, "machine_after": machine(), "workers": rows,
            "identical": identical, "versions": _versions()}


def _versions() -> dict[str, str]:
    from dtsbench.evaluate import versions

    out = versions()
    try:
        from importlib.metadata import version

        out["ray"] = version("ray")
    except Exception:
        pass
    return out


def workers_table(result: dict[str, Any]):
    """``bench_workers``' rows as a rich table: scans/s per worker count and the scaling factor."""
    from rich.table import Table

    t = Table(title="dtsbench bench --workers: the same evaluation with each worker count")
    for col in ("workers", "scans", "wall s", "scans/s", "scaling", "Ray start s"):
        t.add_column(col, justify="right")
    for r in result["workers"]:
        t.add_row(str(r["workers"]), str(r["scans"]), f"{r['wall_s']:.1f}",
                  "-" if r["scans_per_s"] is None else f"{r['scans_per_s']:.2f}",
                  "-" if r["scaling"] is None else f"{r['scaling']:.2f}x",
                  "-" if r["ray_start_s"] is None else f"{r['ray_start_s']:.1f}")
    load = (result.get("machine_before") or {}).get("load_1_5_15")
    t.caption = (("identical records (IoUs) for every count" if result["identical"]
                  else "RECORDS DIFFER between worker counts")
                 + f"; load before {load}; {result['date']}")
    return t
