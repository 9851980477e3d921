"""``dtsbench simulate`` end to end, ``dtsbench inspect`` on its output, and the frozen bytes of
the published simulator version."""
from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dtsbench.cli import main


def _digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def test_simulate_then_inspect(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", str(out), "--sequences", "2", "--frames", "2", "--seed", "9", "--no-progress"]) == 0
    train = out / "training"
    assert sorted(p.name for p in (train / "velodyne").iterdir()) == ["0000", "0001"]
    assert len(list((train / "velodyne" / "0001").glob("*.bin"))) == 2
    capsys.readouterr()
    assert main(["inspect", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == "kitti_tracking"
    assert info["classes"] == ["background", "car", "pedestrian", "cyclist"]
    assert info["labels"]["car"] > 0 and info["labels"]["background"] > 0
    assert info["labels"]["ignore"] > info["labels"]["background"]   # most of a scan is outside the camera


def test_simulate_errors_are_one_line(tmp_path):
    f = tmp_path / "a-file"
    f.write_text("x")
    for extra in ([], ["--sim-version", "7"]):
        target = f if not extra else tmp_path / "out"
        r = subprocess.run([sys.executable, "-m", "dtsbench.cli", "simulate", str(target), "--frames", "1", *extra],
                           capture_output=True, text=True)
        assert r.returncode == 2, r.stderr
        assert r.stderr.startswith("dtsbench: error:") and "Traceback" not in r.stderr
    assert "unknown simulator version 7" in r.stderr


# sha256 of ``simulate(d, sequences=1, frames=2, seed=2024, sim_version=v)`` (every file's path
# and bytes): a published simulator version must not change what it writes. Float results may
# differ on other numpy / open3d builds and on CPUs where Embree or numpy take another vector code
# path, so the check runs only on the kinds of CPU where it was recorded. The first record was made
# on an AVX-512 machine whose AVX-512 extensions were not written down; a second AVX-512 kind
# (AMD EPYC with AVX-512 VBMI2 / BF16 and the rest below) writes other bytes, and at the commit
# that made the first record too (991dceb, run again there on 2026-12-21): the code did not change
# them, the CPU does. A CPU is known by its AVX-512 flags; AVX2 machines skip.
FROZEN_ON = ("2.4.6", "0.20.0", "x86_64")
ZEN4_AVX512 = ("avx512_bf16", "avx512_bitalg", "avx512_vbmi2", "avx512_vnni", "avx512_vpopcntdq",
               "avx512bw", "avx512cd", "avx512dq", "avx512f", "avx512ifma", "avx512vbmi", "avx512vl")
FROZEN_BY_CPU = {
    None: {  # the first record: any other AVX-512 CPU
        2: "a9e499eea013128843004be7b862c0bf549325da019f2b9d7012f0637aec3f5f",
        3: "69e882c0c0f27267bbec1fe1e3c5c6b5182bcdba4db5b8b8fe4f4c20c03b0f29",
    },
    ZEN4_AVX512: {  # recorded 2026-12-21
        2: "3d1940cd6f96fbd7a421c1c9abb9c4ba5e6ff682312fce367e42658c64ff6827",
        3: "178cccb0c97eee901daea853cd864694fc023bdf53e5c5c7e577481a8b1e3c31",
    },
}


def _avx512_flags() -> tuple[str, ...]:
    from dtsbench.runtime.machine import cpu_model_and_flags

    return tuple(sorted(f for f in cpu_model_and_flags()[1] if f.startswith("avx512")))


@pytest.mark.parametrize("version", sorted(FROZEN_BY_CPU[None]))
def test_published_version_writes_the_same_bytes(tmp_path, version):
    import platform

    import open3d

    key = (np.__version__, open3d.__version__, platform.machine())
    flags = _avx512_flags()
    if key != FROZEN_ON:
        pytest.skip(f"bytes recorded on numpy, open3d, machine = {FROZEN_ON}, this is {key}")
    if not flags:
        pytest.skip("bytes recorded on AVX-512 CPUs; this CPU has no AVX-512")
    from dtsbench.sim.writer import simulate

    simulate(tmp_path, sequences=1, frames=2, seed=2024, sim_version=version)
    assert _digest(tmp_path) == FROZEN_BY_CPU.get(flags, FROZEN_BY_CPU[None])[version]


# sim-v4 (simulator version 4) recomputes every hit in float64 and writes points on a 0.1 mm grid
# so that its bytes do not depend on Embree's vector code path: its digest is checked on every
# CPU (recorded on an AVX2 machine without AVX-512), only the numpy and open3d builds must match.
FROZEN_ANY_CPU_ON = ("2.4.6", "0.20.0", "x86_64")
FROZEN_ANY_CPU = {4: "dfda9c7019d01da313b6db7167163c67cdd538f1f8bb315ed1f6f2dcabf87349"}


@pytest.mark.parametrize("version", sorted(FROZEN_ANY_CPU))
def test_cpu_independent_version_writes_the_same_bytes(tmp_path, version):
    import platform

    import open3d

    key = (np.__version__, open3d.__version__, platform.machine())
    if key != FROZEN_ANY_CPU_ON:
        pytest.skip(f"bytes recorded on numpy, open3d, machine = {FROZEN_ANY_CPU_ON}, not {key}")
    from dtsbench.sim.writer import simulate

    simulate(tmp_path, sequences=1, frames=2, seed=2024, sim_version=version)
    assert _digest(tmp_path) == FROZEN_ANY_CPU[version]
