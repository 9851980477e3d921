"""The measured numbers in README.md and docs/*.md are what scripts/docs_numbers.py writes from
the committed JSON files: a stale number (a JSON rerun, a block edited by hand) fails here."""
from __future__ import annotations

from pathlib import Path

import pytest
from scripts_loader import load_script

ROOT = Path(__file__).resolve().parents[1]




@pytest.fixture(scope="module")
def numbers():
    return load_script("docs_numbers")


def test_committed_blocks_equal_what_the_script_writes(numbers):
    stale = []
    for page in numbers.pages():
        text = page.read_text()
        if numbers.render(text, str(page)) != text:
            stale.append(str(page.relative_to(ROOT)))
    assert not stale, f"stale numbers in {stale}: run python scripts/docs_numbers.py"


def test_every_block_is_used_and_the_readme_has_the_headline(numbers):
    used = set()
    for page in numbers.pages():
        used |= {m.group("name") for m in numbers._BLOCK.finditer(page.read_text())}
    assert "headline" in {m.group("name") for m in numbers._BLOCK.finditer((ROOT / "README.md").read_text())}
    assert used <= set(numbers.BLOCKS)


def test_a_block_is_rewritten_and_an_unknown_one_refused(numbers):
    text = "before\n<!-- numbers:headline -->\n| typed by hand | 99.9 |\n<!-- /numbers:headline -->\nafter\n"
    out = numbers.render(text)
    assert "typed by hand" not in out and out.startswith("before\n") and out.endswith("after\n")
    assert "baselines/results/dblidarnet/results.json" in out
    assert numbers.render(out) == out
    with pytest.raises(KeyError, match="unknown numbers block"):
        numbers.render("<!-- numbers:nope -->\n<!-- /numbers:nope -->\n")


def test_readme_is_short_and_starts_with_the_two_commands():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    first_block = text.split("```", 2)[1]
    assert "bash scripts/setup.sh && dtsbench evaluate --segmenter dblidarnet --fuser none,bayes" in first_block
    assert "bash scripts/setup.sh && python3 -m pytest -n 2" in first_block


def test_cli_reference_covers_every_command():
    import typer

    from dtsbench.cli import app

    text = load_script("cli_reference").render()
    for name, cmd in typer.main.get_command(app).commands.items():
        assert f"## dtsbench {name}" in text
        for p in cmd.params:
            if p.param_type_name == "option" and not p.hidden:
                assert p.opts[0] in text, (name, p.opts)


def test_first_run_block_reads_its_json(numbers, tmp_path, monkeypatch):
    assert "not measured yet" in numbers.block_first_run() or "first run takes" in numbers.block_first_run()
    f = tmp_path / "first_run.json"
    f.write_text('{"date": "2026-12-17T03:00:00+00:00", "machine": {"cpu": "Test CPU", "cpus": 2, "load_1min": 0.5},'
                 ' "versions": {"dtsbench": "0.1.0", "torch": "2.13.0+cpu"}, "first_longest_silence_s": 7.0,'
                 ' "test_split_bytes": 875000000, "first_evaluate_s": 210.0, "later_evaluate_s": 100.0}')
    monkeypatch.setattr(numbers, "FIRST_RUN", f)
    text = numbers.block_first_run()
    assert "3.5 min" in text and "7 s" in text and "875 MB" in text and "100 s" in text and "Test CPU" in text


def test_a_results_stamp_names_the_machine_and_its_load(numbers):
    d = {"command": "dtsbench evaluate", "started": "2026-12-18T16:00:00+00:00", "versions": {"dtsbench": "0.1.0"},
         "machine": {"host": "vm", "cpu": "Test CPU", "vector": "avx2", "cpus": 2,
                     "load_1_5_15": [1.25, 1.0, 0.5]}}
    line = numbers.stamp("x", d)
    assert "vm, Test CPU (AVX2), 2 CPUs, load 1.2 before" in line and "not recorded" not in line
    assert "(machine and load not recorded)" in numbers.stamp("x", {"command": "c"})


def test_describe_machine_reads_both_record_shapes():
    from dtsbench.runtime.machine import describe_machine, machine

    now = describe_machine(machine())
    assert "CPUs" in now and "load" in now
    old = {"host": "vm", "cores": 2, "load_1min": 2.08}       # records written before machine() was shared
    assert describe_machine(old) == "vm, 2 CPUs, load 2.1 before"
    assert describe_machine({"cpu": "C", "vector": "avx2", "cpus": 4, "load_1_5_15": [0.5, 1, 1]},
                            load=3.0) == "C (AVX2), 4 CPUs, load 3.0 before"
    assert describe_machine(None) == "machine and load not recorded"
