"""MkDocs hooks (``hooks:`` in mkdocs.yml): the CLI reference is rendered from the typer app at
build time, in place of the ``<!-- cli-reference -->`` marker of docs/cli.md."""
from __future__ import annotations

import importlib.util
from pathlib import Path

MARKER = "<!-- cli-reference -->"


def _cli_reference():
    spec = importlib.util.spec_from_file_location("dtsbench_cli_reference", Path(__file__).with_name("cli_reference.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def on_page_markdown(markdown, page, config, files):  # noqa: ARG001 (mkdocs' signature)
    if MARKER in markdown:
        markdown = markdown.replace(MARKER, _cli_reference().render())
    return markdown
