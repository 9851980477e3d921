"""Corrupted bags and PCDs made from real scans (``scripts/fuzz_inputs.py``): a short seeded run of
every kind of corruption; each ends in exit 0 or one line and exit 2, never a signal. The long
version (200 cases and more) is ``python scripts/fuzz_inputs.py --cases 200``."""
from __future__ import annotations

import pytest

from scripts_loader import load_script
from toydata_benchmark import SHARED_DATA

fuzz = load_script("fuzz_inputs")


@pytest.mark.slow
@pytest.mark.skipif(not (SHARED_DATA / "semantickitti").is_dir(), reason="shared KITTI scans absent")
def test_corrupted_inputs_end_in_exit_0_or_one_line():
    pytest.importorskip("rosbags")
    rows = fuzz.fuzz(len(fuzz.KINDS), seed=7, log=lambda m: None)
    assert {r["kind"] for r in rows} == set(fuzz.KINDS)
    assert not fuzz.broken(rows), fuzz.broken(rows)
    assert all(r["exit"] in (0, 2) for r in rows)
