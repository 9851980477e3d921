"""What the README's main job costs on a fresh machine, first run and later runs -> a JSON file.

    python scripts/bench_first_run.py [--out docs/data/first_run.json] [--fuser none,bayes]

Runs, each in a fresh process and with an empty cache of its own (a temporary DTSBENCH_CACHE for
the embedded benchmark, a temporary NUMBA_CACHE_DIR for the compiled kernels):

1. ``dtsbench evaluate --segmenter dblidarnet --fuser none,bayes``: the first evaluation, as a
   new user runs it (it generates the embedded benchmark's test split and numba compiles its
   kernels);
2. the same evaluation again into a new ``--out``: a later run.

With ``--setup``, first the README's whole first command as one timed shell line, set-up included:
``bash scripts/setup.sh && dtsbench evaluate ...`` in a new virtual environment (``--venv``, default a
temporary one; it needs the package index), recorded as ``first_command_s`` and its longest silence.

It writes the wall seconds of each, the bytes of the generated split, and the longest silence
of each run (the longest time between two lines it printed, from its start to its exit: a
user should never wait more than 10 s in silence), with the date, machine, load averages (before
and after) and versions. Progress goes to a pipe here, so the runs print dtsbench's plain
progress lines. ``scripts/docs_numbers.py`` puts them in the README (block ``first_run``). It
takes minutes and two busy cores: run it on a quiet machine.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

from dtsbench.runtime.machine import machine

ROOT = Path(__file__).resolve().parents[1]


def versions() -> dict:
    """The evaluation records' versions (``dtsbench.evaluation.scorers.versions``), numba besides."""
    from importlib.metadata import PackageNotFoundError, version

    from dtsbench.evaluation.scorers import versions as record_versions

    out = record_versions()
    try:
        out["numba"] = version("numba")
    except PackageNotFoundError:
        pass
    return out


def timed(cmd: list[str], env: dict) -> tuple[float, float, list[str]]:
    """(wall seconds, longest silence in seconds, the lines around that silence) of ``cmd``."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            bufsize=1)
    last, gap, around, prev = t0, 0.0, [], "(start)"
    for line in proc.stdout:
        now = time.perf_counter()
        if now - last > gap:
            gap, around = now - last, [prev, line.strip()[:160]]
        last, prev = now, line.strip()[:160]
    rc = proc.wait()
    end = time.perf_counter()
    if end - last > gap:
        gap, around = end - last, [prev, "(exit)"]
    if rc != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {rc}")
    return end - t0, gap, around


def du(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "data" / "first_run.json")
    ap.add_argument("--fuser", default="none,bayes")
    ap.add_argument("--setup", action="store_true", help="also time set-up + first evaluation as one command")
    ap.add_argument("--venv", type=Path, help="with --setup: the new virtual environment's folder")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="dtsbench-first-run-"))
    try:
        env = dict(os.environ, DTSBENCH_CACHE=str(tmp / "cache"), NUMBA_CACHE_DIR=str(tmp / "numba"))
        whole = {}
        if args.setup:
            venv = args.venv or tmp / "venv"
            subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
            line = (f"bash scripts/setup.sh && dtsbench evaluate --segmenter dblidarnet --fuser {args.fuser} "
                    f"--out {tmp / 'run0'}")
            venv_env = dict(env, PATH=f"{venv / 'bin'}{os.pathsep}{env['PATH']}", PYTHON=str(venv / "bin" / "python"),
                            NUMBA_CACHE_DIR=str(tmp / "numba0"), DTSBENCH_CACHE=str(tmp / "cache0"))
            venv_env.pop("PYTHONPATH", None)
            t, gap, around = timed(["bash", "-c", f"cd {ROOT} && {line}"], venv_env)
            whole = {"first_command": line.rsplit(" --out", 1)[0], "first_command_s": round(t, 1),
                     "first_command_longest_silence_s": round(gap, 1), "first_command_longest_silence_between": around}
        dts = [sys.executable, "-m", "dtsbench.cli"]
        before = machine()
        started = datetime.now(timezone.utc).isoformat(timespec="seconds")
        evaluate = dts + ["evaluate", "--segmenter", "dblidarnet", "--fuser", args.fuser]
        first, first_gap, first_around = timed(evaluate + ["--out", str(tmp / "run1")], env)
        later, later_gap, later_around = timed(evaluate + ["--out", str(tmp / "run2")], env)
        res = json.loads((tmp / "run2" / "results.json").read_text())
        record = {
            "what": "wall seconds of the README's main job on a fresh machine (empty caches), each run a fresh "
                    "process; the longest silence = the longest time between two printed lines",
            "date": started, "machine": before, "load_1min_after": (machine()["load_1_5_15"] or [None])[0],
            "versions": versions(),
            "command": " ".join(["dtsbench", *evaluate[3:]]),
            "test_split_bytes": du(tmp / "cache"),
            "first_evaluate_s": round(first, 1), "later_evaluate_s": round(later, 1),
            "first_longest_silence_s": round(first_gap, 1), "first_longest_silence_between": first_around,
            "later_longest_silence_s": round(later_gap, 1), "later_longest_silence_between": later_around,
            "scans": sum(r["scans"] for r in res["totals"] if r["fuser"] == res["totals"][0]["fuser"]),
            # what `evaluate`'s ms/scan column showed in the later run (the default plan, --workers auto)
            "later_ms_per_scan": {r["fuser"]: round(r["timings_ms"]["end_to_end"], 1) for r in res["totals"]
                                  if r["sequence"] == "total"},
            **whole,
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=1) + "\n")
    print(json.dumps(record, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
