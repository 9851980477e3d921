"""The layout of the package: one direction of flow, and modules a reader can take in.

The pipeline is reader (``datasets/``, ``sim/``) -> Scan -> segmenter (``segmenters/``) -> fuser
(``fusers/``) -> scorer (``metrics/``) -> outputs (``outputs/``), driven by the scan loop and
the execution plan (``evaluation/``), training on top (``training/``), the command last
(``cli/``). These tests read every module's import statements (``ast``, at any depth: a
function-level import counts as much as a module-level one), draw the import graph, and fail when:

* the graph has a cycle (two modules that import each other, directly or around a circle);
* a module imports a higher layer of ``LAYERS`` than its own (an ``if __name__ == "__main__":``
  block, the ``python -m`` entry point of a module, is the one place that may; at most
  ``MAX_MAIN_BLOCKS`` of them);
* a module of ``dtsbench/metrics/`` imports more than labels, ground truth and a schedule need;
* more than ``MAX_TOP_MODULES`` modules sit at the package top;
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
MAX_TOP_MODULES = 12
MAX_MAIN_BLOCKS = 1

LAYERS = (
    ("dtsbench.errors",),
    ("dtsbench.runtime", "dtsbench.data"),
    ("dtsbench.labels", "dtsbench.scan", "dtsbench.projection", "dtsbench.plugins"),
    ("dtsbench.datasets", "dtsbench.sim"),
    ("dtsbench.segmenters", "dtsbench.fusers"),
    ("dtsbench.metrics",),
    ("dtsbench.agent",),
    ("dtsbench.outputs",),
    ("dtsbench.evaluation", "dtsbench.env"),
    ("dtsbench.training",),
    ("dtsbench",),
    ("dtsbench.cli",),
)
"""The layers of the package from the bottom up: a module may import its own layer and those below."""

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


def _layer(name: str) -> int:
    best, level = -1, None
    for i, layer in enumerate(LAYERS):
        for prefix in layer:
            if _within(name, prefix) and len(prefix) > best:
                best, level = len(prefix), i
    if level is None:
        raise AssertionError(f"{name} is in no layer of LAYERS: add its package there")
    return level


def _graph(skip_main: bool) -> dict[str, set[str]]:
    """module -> the dtsbench modules it imports (a name imported from a module counts as the module)."""
    names = {_name(p): p for p in _modules()}
    out: dict[str, set[str]] = {}
    for name, path in names.items():
        deps = set()
        for imported, _ in imports(path, skip_main=skip_main):
            target = imported
            while target and target not in names:
                target = target.rpartition(".")[0]
            if target and target != name:
                deps.add(target)
        out[name] = deps
    return out


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_cycles_are_found():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle():
    cycles = _cycles(_graph(skip_main=False))
    assert not cycles, "import cycles (break each by moving what both need below them):\n" + "\n".join(
        " <-> ".join(c) for c in cycles)


def test_nothing_imports_a_higher_layer():
    bad = []
    for path in _modules():
        name = _name(path)
        for imported, line in imports(path, skip_main=True):
            if _within(imported, "dtsbench") and _layer(imported) > _layer(name):
                bad.append(f"{path.relative_to(PACKAGE.parent)}:{line}: {name} (layer {_layer(name)}) imports "
                           f"{imported} (layer {_layer(imported)})")
    assert not bad, "imports that climb (LAYERS, from the bottom up):\n" + "\n".join(bad)


def test_at_most_one_main_block_climbs():
    blocks = []
    for path in _modules():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        if any(_is_main_block(node) for node in ast.walk(tree)):
            climbs = [n for n, _ in imports(path) if _within(n, "dtsbench") and _layer(n) > _layer(_name(path))]
            if climbs:
                blocks.append(_name(path))
    assert len(blocks) <= MAX_MAIN_BLOCKS, f"main blocks that import a higher layer: {blocks}"


def test_the_package_top_is_small():
    top = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(top) <= MAX_TOP_MODULES, f"{len(top)} modules at the package top (at most {MAX_TOP_MODULES}): {top}"
