"""Compiled kernels: a run that must compile says so in one line (terminal or not), and
``dtsbench kernels`` builds numba's cache so that it need not."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from toydata_benchmark import write_semantic_kitti


def _run(args, env, timeout=600):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout, env=env)


def test_cached_kernels_are_listed_and_inline_helpers_are_not():
    from dtsbench.runtime.kernels import dispatchers

    names = [n for n, _ in dispatchers()]
    assert "dtsbench.fusers.bayes._odds_step" in names
    assert not [n for n in names if n.endswith("_atan2_jit")]  # inline="always": no cache of its own


@pytest.mark.slow
def test_empty_cache_is_announced_then_built(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    code = "from dtsbench.runtime.kernels import uncached; print(len(uncached()))"
    p = _run(["-c", code], env)
    assert p.returncode == 0 and int(p.stdout) > 0, p.stderr

    # no terminal: the notice is one plain line on stderr before the run
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=1, n_frames=2, n_points=100, seed=1)
    p = _run(["-m", "dtsbench.cli", "evaluate", "--data", str(root), "--segmenter", "oracle", "--fuser", "bayes",
              "--out", str(tmp_path / "run"), "--no-progress"], env)
    assert p.returncode == 0, p.stderr
    notices = [line for line in p.stderr.splitlines() if "numba kernels are not cached yet" in line]
    assert len(notices) == 1 and notices[0].startswith("dtsbench: ")

    p = _run(["-m", "dtsbench.cli", "kernels"], env)
    assert p.returncode == 0, p.stderr
    assert "kernels cached" in p.stderr and "still uncached" not in p.stderr
    p = _run(["-c", code], env)
    assert p.stdout.strip() == "0"
