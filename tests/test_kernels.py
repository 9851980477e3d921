"""Compiled kernels: a run that must compile says so in one line (terminal or not), and
``dtsbench kernels`` builds numba's cache so that it need not."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from toydata_benchmark import write_semantic_kitti


def _run(args, env, timeout=600):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout, env=env)


def test_cached_kernels_are_listed_and_inline_helpers_are_not():
    from dtsbench.runtime.kernels import dispatchers

    names = [n for n, _ in dispatchers()]
    assert "dtsbench.fusers.bayes._odds_step" in names
    assert not [n for n in names if n.endswith("_atan2_jit")]  # inline="always": no cache of its own


UNCACHED = ("dtsbench.fusers.bayes._odds_step", "dtsbench.fusers.nn_search._transform",  # the run compiles these
            "dtsbench.fusers.nn_search._brute")                                              # `kernels` this one


def _seed_cache_but(env: dict, left_out: tuple[str, ...]) -> None:
    """Copy this environment's built kernel cache into env's NUMBA_CACHE_DIR, less ``left_out``'s
    index files (the others take minutes to compile and go through the same code)."""
    from dtsbench.runtime.kernels import cache_dir, dispatchers

    where = ("import json; from dtsbench.runtime.kernels import cache_dir, dispatchers; "
             "print(json.dumps({n: [cache_dir(d), d._cache._cache_file._index_path] for n, d in dispatchers()}))")
    target = json.loads(_run(["-c", where], env).stdout)
    for name, disp in dispatchers():
        src, dst = Path(cache_dir(disp)), Path(target[name][0])
        if src.is_dir():
            shutil.copytree(src, dst, ignore=shutil.ignore_patterns("*.pyc"), dirs_exist_ok=True)
    for name in left_out:
        Path(target[name][1]).unlink(missing_ok=True)


@pytest.mark.slow
def test_empty_cache_is_announced_then_built(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    code = "from dtsbench.runtime.kernels import uncached; print(len(uncached()))"
    p = _run(["-c", code], env)
    assert p.returncode == 0 and int(p.stdout) == 19, p.stderr   # an empty cache: all of them
    from dtsbench.runtime.kernels import uncached

    _seed_cache_but(env, UNCACHED)
    if not uncached():   # this environment's cache is built (scripts/setup.sh builds it): it was seeded
        p = _run(["-c", code], env)
        assert int(p.stdout) == len(UNCACHED), p.stderr

    # no terminal: the notice is one plain line on stderr before the run
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=1, n_frames=2, n_points=100, seed=1)
    p = _run(["-m", "dtsbench.cli", "evaluate", "--data", str(root), "--segmenter", "oracle", "--fuser", "bayes",
              "--out", str(tmp_path / "run"), "--no-progress"], env)
    assert p.returncode == 0, p.stderr
    notices = [line for line in p.stderr.splitlines() if "numba kernels are not cached yet" in line]
    assert len(notices) == 1 and notices[0].startswith("dtsbench: ")
    assert any(line.startswith("dtsbench: kernel dtsbench.fusers.") and " compiled (" in line
               for line in p.stderr.splitlines())   # a line per kernel this run compiled

    p = _run(["-m", "dtsbench.cli", "kernels"], env)
    assert p.returncode == 0, p.stderr
    assert "kernels cached" in p.stderr and "still uncached" not in p.stderr
    todo = int(p.stderr.split("kernels' cache (")[1].split()[0])
    assert sum(" compiled (" in line for line in p.stderr.splitlines()) == todo   # a line per kernel
    p = _run(["-c", code], env)
    assert p.stdout.strip() == "0"


KERNEL = "import numba\n\n@numba.njit(cache=True)\ndef twice(x):\n    return 2 * x\n"


@pytest.mark.parametrize("user_dir", [False, True])
def test_cache_is_found_where_numba_writes_it(tmp_path, user_dir):
    """A module outside the package (as a wheel install puts it): its kernel, compiled in one process,
    is found cached by the next one, in NUMBA_CACHE_DIR when set, else in __pycache__ beside it."""
    mod = tmp_path / "site" / "kmod.py"
    mod.parent.mkdir()
    mod.write_text(KERNEL)
    env = dict(os.environ, PYTHONPATH=f"{mod.parent}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    env.pop("NUMBA_CACHE_DIR", None)
    if user_dir:
        env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba-cache")
    check = ("import kmod, sys; from dtsbench.runtime.kernels import _cached, cache_dir; "
             "c = _cached(kmod.twice); sys.argv[1:] and kmod.twice(3); print(c, cache_dir(kmod.twice))")
    assert _run(["-c", check], env).stdout.split()[0] == "False"
    assert _run(["-c", check, "compile"], env).returncode == 0
    cached, where = _run(["-c", check], env).stdout.split()
    assert cached == "True"
    assert where.startswith(env["NUMBA_CACHE_DIR"]) if user_dir else where == str(mod.parent / "__pycache__")
    assert any(p.suffix == ".nbi" for p in Path(where).rglob("*"))


def test_watch_prints_a_line_per_kernel_and_never_stays_silent(monkeypatch):
    """``watch`` (what ``dtsbench kernels`` and a first ``evaluate`` run under): one line as each
    kernel's cache appears, and a line whenever ``quiet`` seconds pass without one."""
    import time

    from dtsbench.runtime import kernels

    left = ["a.k1", "a.k2"]
    monkeypatch.setattr(kernels, "uncached", lambda: list(left))
    lines: list[tuple[float, str]] = []
    t0 = time.perf_counter()
    with kernels.watch(lambda m: lines.append((time.perf_counter() - t0, m)), list(left), every=0.05, quiet=0.2):
        time.sleep(1.5)
        left.remove("a.k1")
        time.sleep(0.3)
        left.remove("a.k2")
        time.sleep(0.2)
    text = [m for _, m in lines]
    assert [m.split()[2] for m in text if " compiled (" in m] == ["a.k1", "a.k2"]
    assert "(1/2," in text[[i for i, m in enumerate(text) if "a.k1" in m][0]]
    assert any("2 to go" in m for m in text) and any("1 to go" in m for m in text)
    stamps = [0.0, *(t for t, _ in lines)]
    assert max(b - a for a, b in zip(stamps, stamps[1:])) < 1.2   # without the quiet lines: 1.5 s


ONE_FORM = """
import numpy as np
from dtsbench.fusers import bayes, nn_search
from dtsbench.fusers.bayes import BayesFuser
from dtsbench.scan import Scan

rng = np.random.default_rng(0)
pts = (rng.random((200, 4)) * 20).astype(np.float32)
frozen = pts.copy(); frozen.flags.writeable = False
for a, b in ((pts, pts + 0.01), (frozen, frozen[:, :3]), (pts[:, :3], frozen)):   # writable, read-only, strided
    nn_search.nearest_within(a, b, 0.5)
    nn_search.nearest_within(a[:8] * 1e-3, b[:8] * 1e-3, 0.5)   # the exact search next to the sensor
    nn_search.transform_points(a, np.eye(4))
f = BayesFuser(pose="data")
probs = np.full((200, 4), 0.25, np.float32)
ro = probs.copy(); ro.flags.writeable = False
for t, p in enumerate((probs, ro, probs[:, ::-1], probs.astype(np.float64))):
    f.update(Scan(pts, frame=t), p)
from dtsbench.fusers import objects
g = np.stack(np.meshgrid(np.arange(-20, 20, 0.5), np.arange(-20, 20, 0.5)), -1).reshape(-1, 2)
ground = np.c_[g, np.full(len(g), -1.7)]
bx, by, bz = np.meshgrid(np.arange(0, 4, 0.1), np.arange(0, 1.8, 0.1), np.arange(0, 1.5, 0.1))
car = np.stack([bx.ravel(), by.ravel(), bz.ravel()], 1) + [8.0, 3.0, -1.6]
prev = np.concatenate([ground, car]).astype(np.float32)
cur = np.concatenate([ground, car + [0.0, 1.0, 0.0]]).astype(np.float32)
fp, fc = prev.copy(), cur.copy(); fp.flags.writeable = False; fc.flags.writeable = False
wide = np.c_[cur, np.ones(len(cur), np.float32)]
for a, b in ((prev, cur), (fp, fc), (np.asfortranarray(prev), wide[:, :3]), (prev.astype(np.float64), wide)):
    assert objects.compensate_objects(a, b).moved   # the car moved a metre: found, whatever the arrays
print({n: len(getattr(m, n).signatures) for m, n in ((bayes, "_odds_step"), (nn_search, "_transform"),
       (nn_search, "_build"), (nn_search, "_query"), (nn_search, "_brute"), (objects, "_bev_cells"),
       (objects, "_cluster_stats"), (objects, "_grid_build"), (objects, "_grid_nearest"),
       (objects, "_kabsch_2d"), (objects, "_apply_each"))})
"""


def test_a_kernel_compiles_once_whatever_the_arrays_writability_and_strides():
    """Writable, read-only and strided inputs are three numba types: each would compile (and cache)
    the kernel again, a minute for the association's search."""
    p = _run(["-c", ONE_FORM], dict(os.environ))
    assert p.returncode == 0, p.stderr
    assert set(eval(p.stdout).values()) == {1}, p.stdout
