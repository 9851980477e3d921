"""The layout of the package: one direction of flow, and modules a reader can take in.

The pipeline is reader (``datasets/``) -> stream (``scan``, ``env``) -> segmenter
(``segmenters/``) -> fuser (``fusers/``) -> scorer (``metrics/``) -> report (``report``,
``tables``, ``plots``), driven by the evaluation loop (``evaluation/``) and the command
(``cli/``). These tests read every module's import statements (``ast``, at any depth: a
function-level import counts as much as a module-level one) and fail when:

* a module of ``dtsbench/metrics/`` imports anything above the scores (the agent, the
  evaluation, the CLI): metrics take labels, ground truth and a schedule;
* a module outside ``dtsbench/cli/`` imports the CLI (an ``if __name__ == "__main__":`` block,
  the ``python -m`` entry point of a module, is the one place that may);
* a module is over ``MAX_LINES`` lines without a line starting ``Long because:`` in its module
  docstring that says why.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "dtsbench"
MAX_LINES = 450
REASON = "Long because:"

METRICS_MAY_IMPORT = ("dtsbench.labels", "dtsbench.scan", "dtsbench.errors", "dtsbench.fusers.association",
                      "dtsbench.metrics")
"""What ``dtsbench/metrics/`` may import of dtsbench (itself included); numpy and the standard library besides."""

LONG_ELSEWHERE = {
}
"""Modules over the limit that this layout does not yet hold to, each with why; the test fails once
one of them no longer needs the exception, so that the list only ever shrinks."""


def _modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def _name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_main_block(node: ast.AST) -> bool:
    """``if __name__ == "__main__":``"""
    if not isinstance(node, ast.If) or not isinstance(node.test, ast.Compare):
        return False
    t = node.test
    sides = [t.left, *t.comparators]
    return (len(sides) == 2 and any(isinstance(s, ast.Name) and s.id == "__name__" for s in sides)
            and any(isinstance(s, ast.Constant) and s.value == "__main__" for s in sides))


def imports(path: Path, *, skip_main: bool = False, module: str | None = None) -> list[tuple[str, int]]:
    """(module imported, line) of every import statement in ``path`` (the module ``module``,
    by default its name under dtsbench/), relative ones resolved; ``from a import b`` gives
    ``a.b`` (b may be a module or a name in a)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    module = _name(path) if module is None else module
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out: list[tuple[str, int]] = []

    def visit(node: ast.AST) -> None:
        if skip_main and _is_main_block(node):
            return
        if isinstance(node, ast.Import):
            out.extend((a.name, node.lineno) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")
                up = up[: len(up) - (node.level - 1)]
                base = ".".join([*up, *([base] if base else [])])
            out.extend((f"{base}.{a.name}" if a.name != "*" else base, node.lineno) for a in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return out


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def test_imports_are_found_at_any_depth(tmp_path):
    mod = tmp_path / "m.py"
    mod.write_text("import os\n\ndef f():\n    from dtsbench.cli import main\n    if True:\n"
                   "        import dtsbench.agent as a\n    from ..evaluation import loop\n\n"
                   "if __name__ == '__main__':\n    from dtsbench.cli import x\n")
    found = [n for n, _ in imports(mod, module="dtsbench.metrics.m")]
    assert found == ["os", "dtsbench.cli.main", "dtsbench.agent", "dtsbench.evaluation.loop", "dtsbench.cli.x"]
    assert "dtsbench.cli.x" not in [n for n, _ in imports(mod, skip_main=True, module="dtsbench.metrics.m")]


def test_metrics_import_nothing_above_the_scores():
    bad = []
    for path in sorted((PACKAGE / "metrics").rglob("*.py")):
        for name, line in imports(path):
            if _within(name, "dtsbench") and not any(_within(name, ok) for ok in METRICS_MAY_IMPORT):
                bad.append(f"{path.relative_to(PACKAGE.parent)}:{line}: imports {name}")
    assert not bad, ("dtsbench/metrics/ scores labels, ground truth and a schedule; it may import only "
                     f"{', '.join(METRICS_MAY_IMPORT)} of dtsbench:\n" + "\n".join(bad))


def test_only_the_cli_imports_the_cli():
    bad = []
    for path in _modules():
        if _within(_name(path), "dtsbench.cli"):
            continue
        for name, line in imports(path, skip_main=True):
            if _within(name, "dtsbench.cli"):
                bad.append(f"{path.relative_to(PACKAGE.parent)}:{line}: imports {name}")
    assert not bad, "only dtsbench/cli/ (and a module's __main__ block) may import the CLI:\n" + "\n".join(bad)


def _long_without_reason() -> dict[str, int]:
    out = {}
    for path in _modules():
        text = path.read_text(encoding="utf-8")
        n = len(text.splitlines())
        if n <= MAX_LINES:
            continue
        doc = ast.get_docstring(ast.parse(text)) or ""
        if not any(line.strip().startswith(REASON) for line in doc.splitlines()):
            out[path.relative_to(PACKAGE.parent).as_posix()] = n
    return out


def test_no_long_module_without_a_stated_reason():
    bad = {p: n for p, n in _long_without_reason().items() if p not in LONG_ELSEWHERE}
    assert not bad, (f"modules over {MAX_LINES} lines need a line '{REASON} ...' in their module docstring, "
                     "or a split: " + ", ".join(f"{p} ({n} lines)" for p, n in sorted(bad.items())))


@pytest.mark.parametrize("path", sorted(LONG_ELSEWHERE))
def test_the_exceptions_are_still_needed(path):
    assert path in _long_without_reason(), (
        f"{path} is no longer over {MAX_LINES} lines without a reason: remove it from LONG_ELSEWHERE")
