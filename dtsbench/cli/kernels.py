"""``dtsbench kernels``: compile dtsbench's numba kernels into their on-disk cache ahead of the first run."""
from __future__ import annotations

import time

import typer

from dtsbench.cli import app


def build(log) -> None:
    """Compile every uncached kernel through the code that uses it: an evaluation of two simulated
    scans with every built-in fuser, through DBLiDARNet's fast-numba runner where its kernels are uncached."""
    import tempfile
    import numpy as np
    from dtsbench.evaluation.evaluate import evaluate
    from dtsbench.fusers.nn_search import nearest_within
    from dtsbench.runtime.kernels import uncached, watch
    from dtsbench.sim.writer import simulate
    before = uncached()
    log(f"dtsbench: building the numba kernels' cache ({len(before)} not cached yet)")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp, watch(log, before):
        root = simulate(f"{tmp}/sim", sequences=1, frames=2, seed=0)
        net = any(name.startswith("dtsbench.segmenters.") for name in before)
        for seg, opts in (("dblidarnet", {"backend": "fast-numba"}),) * net + (("oracle", {}),):
            try:
                evaluate(root, segmenter=seg, segmenter_opts=opts, fusers="none,bayes,vote,ema",
                         max_frames=2, progress=False, figure=False, command="dtsbench kernels")
            except Exception as exc:  # e.g. no shipped weights: the fusers' kernels still compile
                log(f"dtsbench: warning: kernels through {seg}: {' '.join(str(exc).split())}")
        # the association's exact search of the points next to the sensor (rare in real scans)
        pts = ((np.random.default_rng(0).random((64, 3)) - 0.5) * 0.5).astype(np.float32)
        nearest_within(pts, pts + np.float32(0.01), 0.5)
    left = uncached()
    log(f"dtsbench: kernels cached ({len(before) - len(left)} compiled in {time.perf_counter() - t0:.0f} s"
        + (f"; still uncached: {', '.join(left)}" if left else "") + ")")


@app.command()
def kernels() -> None:
    """Compile dtsbench's numba kernels (the Bayes update, the association's search, DBLiDARNet's fast-numba runner) into their on-disk cache, so that the first evaluation does not pause for them. scripts/setup.sh runs it; a no-op when they are cached."""
    build(lambda m: typer.echo(m, err=True))
