"""The sequences of an evaluation as Ray tasks (a ``ray`` plan: ``--workers N``, ``--ray-address``).

Each sequence is one task scored as this process would (``scorers.score_sequence``); how the tasks
run, and are retried, is in ``docs/scaling.md``. Needs ``dtsbench[scale]``.
"""
from __future__ import annotations

import contextlib
import hashlib
import sys
import time
from typing import Any, Iterable, Iterator, Mapping

from dtsbench.errors import DtsbenchError
from dtsbench.evaluation.loop import open_agent
from dtsbench.evaluation.plan import SERIAL
from dtsbench.evaluation.scorers import score_sequence
from dtsbench.runtime.threads import ONE_THREAD_ENV, one_thread_process, usable_cores


class RayStartError(DtsbenchError):
    """Ray did not start (``local``: a local instance this process tried to start) or could not be joined."""

    def __init__(self, message: str, local: bool):
        super().__init__(message)
        self.local = local


class RaySession:
    """A Ray instance for one run: joins ``address`` ("auto", "HOST:PORT"), uses this process's, else
    starts a local one with ``num_cpus`` single-threaded workers and stops it at the end."""

    def __init__(self, num_cpus: int | None = None, address: str | None = None):
        self.num_cpus, self.address, self.started = num_cpus, address, False

    def __enter__(self):
        try:
            import ray
        except ImportError:
            raise DtsbenchError("--workers > 1 and --ray-address run on Ray, which is not installed: "
                                "pip install 'dtsbench[scale]' (or pip install ray)") from None
        if ray.is_initialized():
            return ray
        import logging
        kwargs: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR,
                                      configure_logging=True, runtime_env={"env_vars": dict(ONE_THREAD_ENV)})
        if self.address:
            reach(self.address)
        try:
            if self.address:
                ray.init(address=self.address, **kwargs)
            else:
                n = self.num_cpus or usable_cores()
                print(f"dtsbench: starting a local Ray instance with {n} single-threaded workers", file=sys.stderr)
                # never a `ray start` cluster found by chance; workers at this process's priority
                ray.init(address="local", num_cpus=n, _system_config={"worker_niceness": 0}, **kwargs)
        except Exception as exc:   # Ray's start-up timeout on a busy machine is a bare Exception
            where = f"the Ray cluster at {self.address}" if self.address else "a local Ray instance"
            with contextlib.suppress(Exception):   # what a half-started instance left behind
                ray.shutdown()
            raise RayStartError(f"cannot start or join {where}: {_first_line(exc)}",
                                local=not self.address) from None
        self.started = True
        return ray

    def __exit__(self, *exc):
        if self.started:
            import ray
            ray.shutdown()
        return False


CONNECT_TIMEOUT_S = 10.0
"""Seconds ``--ray-address HOST:PORT`` has to answer a TCP connection (Ray retries for minutes)."""


def reach(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """Refuse a ``HOST:PORT`` (or ``ray://HOST:PORT``) that does not accept a connection in
    ``timeout`` seconds; "auto" and other forms are left to Ray."""
    import socket
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit() or not host:
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        raise RayStartError(f"cannot join the Ray cluster at {address}: nothing answers there "
                            f"({exc.strerror or type(exc).__name__}, {timeout:g} s); start it with "
                            "`ray start --head` or check the address", local=False) from None


def cluster_cpus(ray) -> int:
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


# -- the worker side ----------------------------------------------------------------------------
_CACHE: dict[str, Any] = {}


def run_sequence_task(blob: bytes, seq_id: str, counter=None):
    """One sequence in a worker: ``score_sequence`` on the agent of the pickled recipe ``blob`` (built
    once per worker process and run); its SequenceResult."""
    one_thread_process()
    key = hashlib.sha256(blob).hexdigest()
    if key not in _CACHE:
        from ray import cloudpickle
        recipe = cloudpickle.loads(blob)
        agent, dataset, _ = open_agent(**recipe["agent"])
        _CACHE.clear()  # one run at a time per worker
        _CACHE[key] = (recipe, agent, dataset)
    recipe, agent, dataset = _CACHE[key]

    class _Bar:  # scans done -> the driver's progress bar, at most ~5 messages a second
        pending, last = 0, 0.0

        def update(self, k, flush=False):
            self.pending += k
            if counter is not None and self.pending and (flush or time.monotonic() - self.last > 0.2):
                counter.add.remote(self.pending)
                self.pending, self.last = 0, time.monotonic()

    bar = _Bar()
    try:
        out = score_sequence(agent, dataset.sequence(seq_id), dataset.classes, recipe["scorers"],
                             max_frames=recipe["max_frames"], plan=SERIAL, bar=bar)
    except DtsbenchError as exc:
        # DataError / OutputError do not unpickle from their args: the same one line, plainly
        raise DtsbenchError(str(exc)) from None
    bar.update(0, flush=True)
    return out


class _Counter:
    """Scans finished by all workers since the driver last asked."""

    n = 0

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
                  address: str | None = None, bar=None) -> Iterator[tuple[str, Any]]:
    """``(sequence id, SequenceResult)`` of every sequence of ``todo`` as its task finishes, at most ``workers``
    at once (None: the cluster's CPUs); ``bar`` counts all workers' scans. A failure cancels the rest."""
    queue = list(todo)
    if not queue:
        return
    with RaySession(num_cpus=workers, address=address) as ray:
        limit = workers or cluster_cpus(ray)
        blob_ref = ray.put(ray.cloudpickle.dumps(dict(recipe)))
        counter = ray.remote(num_cpus=0)(_Counter).remote() if bar is not None else None
        task = ray.remote(num_cpus=1, max_retries=1, retry_exceptions=False)(run_sequence_task)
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
                with contextlib.suppress(Exception):  # already finished or gone
                    ray.cancel(ref, force=True)


def ray_else(on_ray: Iterator, here: Iterator, log) -> Iterator:
    """``on_ray``'s items, or ``here``'s (said through ``log``) where the local Ray instance it starts
    fails to start (``--workers auto``); a named cluster's error stands."""
    try:
        first = next(on_ray)
    except StopIteration:
        here.close()
        return
    except RayStartError as exc:
        if not exc.local:
            raise
        log(f"dtsbench: {exc}; running the sequences in this process instead")
        yield from here
        return
    here.close()
    try:
        yield first
        yield from on_ray
    finally:
        on_ray.close()

