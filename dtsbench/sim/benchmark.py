"""The embedded benchmark: named sets of simulated sequences (a fixed seed per split, so a name
fixes the bytes), generated on first use into ``<cache>/<name>/<split>/`` as a KITTI tracking root.

The cache is ``$DTSBENCH_CACHE``, else ``$XDG_CACHE_HOME/dtsbench``, else ``~/.cache/dtsbench``; a
split is complete once its marker ``.complete`` (written last) matches its spec, else regenerated.
"""
from __future__ import annotations

import fcntl
import json
import os
import shutil
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from dtsbench.errors import DtsbenchError

MARKER = ".complete"


@dataclass(frozen=True)
class SplitSpec:
    seed: int
    sequences: int
    frames: int


@dataclass(frozen=True)
class BenchmarkSpec:
    name: str
    description: str
    splits: dict[str, SplitSpec]
    sim_version: int = 2


def _benchmark(name: str, sim_version: int, description: str, **splits: tuple[int, int, int]) -> BenchmarkSpec:
    """A BenchmarkSpec from ``split=(seed, sequences, frames)`` keywords."""
    return BenchmarkSpec(name, description, {k: SplitSpec(*v) for k, v in splits.items()}, sim_version)


TRAIN_TEST_V2 = {"train": (20240101, 12, 100), "test": (20240202, 4, 100)}
"""sim-v2's train and test splits: seed, sequences, frames (sim-v3 reuses them)."""

BENCHMARKS: dict[str, BenchmarkSpec] = {spec.name: spec for spec in (
    _benchmark(
        "sim-v2", 2,
        "Simulated HDL-64E drives through procedural streets with side streets (cars, "
        "pedestrians, cyclists), KITTI tracking layout with exact point labels; "
        "train 12 x 100 scans, test 4 x 100 scans, val 8 x 50 scans (streets of its own), "
        "test2 4 x 100 scans (a second test set on new streets).",
        **TRAIN_TEST_V2,
        val=(20240303, 8, 50),      # streets of their own, for choosing checkpoints (docs/training.md)
        test2=(20240404, 4, 100),   # a second test set on new streets
    ),
    _benchmark(
        "sim-v3", 3,
        "sim-v2's streets and seeds with a rolling-shutter sensor and per-laser range offsets "
        "and intensity gains; train 12 x 100 scans, test 4 x 100 scans.",
        **TRAIN_TEST_V2,
    ),
    _benchmark(
        "sim-v4", 4,
        "KITTI's measured HDL-64E (laser elevations and heights, reflectance), rolling shutter, "
        "streets with van / truck / street-furniture clutter; train 12 x 100, test 4 x 100 scans.",
        train=(20261217, 12, 100), test=(20261218, 4, 100),
    ),
)}
DEFAULT_BENCHMARK = "sim-v2"


def cache_dir() -> Path:
    """The folder benchmarks are generated into."""
    env = os.environ.get("DTSBENCH_CACHE")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "dtsbench"


def get_benchmark(name: str) -> BenchmarkSpec:
    try:
        return BENCHMARKS[name]
    except KeyError:
        raise DtsbenchError(f"unknown benchmark {name!r}; known: {', '.join(sorted(BENCHMARKS))}") from None


def _split(spec: BenchmarkSpec, split: str) -> SplitSpec:
    try:
        return spec.splits[split]
    except KeyError:
        raise DtsbenchError(
            f"benchmark {spec.name!r} has no split {split!r}; splits: {', '.join(sorted(spec.splits))}"
        ) from None


def is_complete(root: Path, spec: BenchmarkSpec, split: str) -> bool:
    try:
        info = json.loads((root / MARKER).read_text())
    except (OSError, ValueError):
        return False
    return (info.get("name") == spec.name and info.get("split") == split
            and info.get("spec") == asdict(_split(spec, split)) and info.get("sim_version") == spec.sim_version)


def benchmark_path(name: str = DEFAULT_BENCHMARK, split: str = "test", progress: bool = True) -> Path:
    """The KITTI-tracking root of a benchmark split, generated into the cache on first use (with a
    progress bar if ``progress``); safe against concurrent callers (a file lock) and interrupted runs."""
    spec = get_benchmark(name)
    _split(spec, split)  # an unknown split is refused before any generation
    base = cache_dir() / spec.name
    root = base / split
    if is_complete(root, spec, split):
        return root
    try:
        base.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DtsbenchError(f"{base}: cannot create the benchmark cache folder ({exc.strerror}); set DTSBENCH_CACHE") from None
    with open(base / f".{split}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if is_complete(root, spec, split):
            return root
        generate(spec, split, root, progress=progress)
    return root


def generate(spec: BenchmarkSpec, split: str, root: Path, progress: bool = True) -> Path:
    """(Re)generate one split into ``root`` (replacing whatever is there)."""
    from dtsbench.sim.writer import simulate

    sp = _split(spec, split)
    for stale in root.parent.glob(f".{root.name}.partial-*"):   # left by interrupted runs
        shutil.rmtree(stale, ignore_errors=True)
    tmp = root.parent / f".{root.name}.partial-{os.getpid()}"
    if progress:
        print(f"dtsbench: generating benchmark {spec.name} split {split} into {root} (once)", file=sys.stderr)
    try:
        simulate(tmp, sequences=sp.sequences, frames=sp.frames, seed=sp.seed, progress=bool(progress),
                 sim_version=spec.sim_version)
        marker = {"name": spec.name, "split": split, "spec": asdict(sp), "sim_version": spec.sim_version}
        (tmp / MARKER).write_text(json.dumps(marker, sort_keys=True) + "\n")
        if root.exists():
            shutil.rmtree(root)
        os.replace(tmp, root)
    except BaseException:  # a full disk, an interrupt: leave no half-made copy behind
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return root
