"""Corrupted bags and PCDs made from real scans (``scripts/fuzz_inputs.py``): a short seeded run of
every kind of corruption; each ends in exit 0 or one line and exit 2, never a signal. The long
version (200 cases and more) is ``python scripts/fuzz_inputs.py --cases 200``.

Each case runs in a process of its own forked from one that has made the run's slow imports (torch,
Open3D, matplotlib: most of a case's time) once (``forked_cli``); the script's own ``run_case`` judges
each, as in the long version."""
from __future__ import annotations

import types

import pytest

from forked_cli import ForkedCli, as_subprocess_run
from scripts_loader import load_script
from toydata_benchmark import SHARED_DATA

fuzz = load_script("fuzz_inputs")


@pytest.mark.slow
@pytest.mark.skipif(not (SHARED_DATA / "semantickitti").is_dir(), reason="shared KITTI scans absent")
def test_corrupted_inputs_end_in_exit_0_or_one_line(monkeypatch):
    pytest.importorskip("rosbags")
    cli = ForkedCli()
    try:
        monkeypatch.setattr(fuzz, "subprocess", types.SimpleNamespace(run=as_subprocess_run(cli)))
        rows = fuzz.fuzz(len(fuzz.KINDS), seed=7, log=lambda m: None)
        assert cli.count == len(fuzz.KINDS)    # every case went through the forked runs
    finally:
        cli.close()
    assert {r["kind"] for r in rows} == set(fuzz.KINDS)
    assert not fuzz.broken(rows), fuzz.broken(rows)
    assert all(r["exit"] in (0, 2) for r in rows)
