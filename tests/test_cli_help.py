"""``dtsbench COMMAND --help`` at 80 columns: every option name and help word whole (rich cuts a
squeezed column with an ellipsis), and ``evaluate --help`` at most 150 lines."""
from __future__ import annotations

import re

import pytest
from typer.main import get_command
from typer.testing import CliRunner

from dtsbench.cli import app

COMMANDS = sorted(get_command(app).commands)


def _help(command: str) -> str:
    r = CliRunner().invoke(app, [command, "--help"], env={"COLUMNS": "80", "TERMINAL_WIDTH": "80"})
    assert r.exit_code == 0, r.output
    return r.output


@pytest.mark.parametrize("command", COMMANDS)
def test_help_cuts_no_word_at_80_columns(command):
    text = _help(command)
    assert max(map(len, text.splitlines())) <= 80
    assert "…" not in text
    words = set(re.split(r"[\s│╭╮╰╯─]+", text))
    for param in get_command(app).commands[command].params:
        for name in [*param.opts, *param.secondary_opts]:
            assert name in words or param.param_type_name == "argument", (command, name)
        for word in (param.help or "").split():
            assert word in words, (command, param.name, word)


def test_evaluate_help_fits_150_lines():
    text = _help("evaluate")
    assert len(text.splitlines()) <= 150
    for panel in ("Data", "Segmenter and fusers", "Output", "Streaming and consistency", "Run"):
        assert f"─ {panel} ─" in text


def test_render_help_says_what_the_figures_show():
    text = " ".join(_help("render").split())
    assert "one row per scan" in text and "first fuser other than none" in text
