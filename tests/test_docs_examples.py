"""Every python code block of the README and docs/ runs as written, on small embedded data: the data
paths the blocks name are pointed at a 3-scan simulated KITTI-tracking sequence and a tiny
SemanticKITTI folder, and the blocks run in a temporary folder. The README's fuser runs through its
own `dtsbench evaluate` line; the plugin page's included example runs through `evaluate` too."""
from __future__ import annotations

import json
import re
import shlex
import shutil
from pathlib import Path

import pytest

from dtsbench.cli import main

from toydata_benchmark import write_semantic_kitti

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
FENCE = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
INCLUDE = re.compile(r'^--8<-- "([^"]+)"\s*$', re.M)


def blocks(lang: str = "python") -> list[tuple[str, str]]:
    """(page:line, code) of every ```python block, snippet includes (--8<-- "file") resolved."""
    out = []
    for page in PAGES:
        text = page.read_text()
        for m in FENCE.finditer(text):
            code = INCLUDE.sub(lambda inc: (REPO / inc.group(1)).read_text(), m.group(1))
            out.append((f"{page.relative_to(REPO)}:{text[:m.start()].count(chr(10)) + 1}", code))
    return out


BLOCKS = blocks()


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict[str, str]:
    """The data paths the blocks name -> small data of the same layout."""
    from dtsbench.sim.writer import simulate

    tmp = tmp_path_factory.mktemp("docs-data")
    sk = write_semantic_kitti(tmp / "sk", n_seqs=1, n_points=300)
    pred = tmp / "pred"
    for labels in sorted(Path(sk).glob("sequences/*/labels")):   # its ground truth as a submission folder
        shutil.copytree(labels, pred / labels.relative_to(sk).parent / "predictions")
    return {"path/to/kitti_tracking": str(simulate(tmp / "kt", sequences=1, frames=3, seed=0)),
            "../shared/data/semantickitti": str(sk), "path/to/predictions": str(pred)}


def _run(code: str, data: dict[str, str], where: Path) -> dict:
    for name, path in data.items():
        code = code.replace(f'"{name}"', repr(path))
    ns: dict = {"__name__": "docs_example"}
    exec(compile(code, str(where), "exec"), ns)
    return ns


def test_the_pages_hold_the_blocks_this_test_runs():
    pages = {where.split(":")[0] for where, _ in BLOCKS}
    assert {"README.md", "docs/gymnasium.md", "docs/plugins.md", "docs/datasets.md"} <= pages
    assert all("--8<--" not in code for _, code in BLOCKS)


@pytest.mark.parametrize("where,code", BLOCKS, ids=[w for w, _ in BLOCKS])
def test_block_runs_as_written(where, code, data, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    ns = _run(code, data, tmp_path / "block.py")
    if "env" in ns:   # the Gymnasium loop ran to the sequence's end
        assert ns["terminated"] and 0.0 <= ns["reward"] <= 1.0


def test_readme_fuser_runs_through_its_command_with_the_bayes_association(data, tmp_path, monkeypatch):
    from dtsbench.fusers.bayes import BayesFuser

    readme = (REPO / "README.md").read_text()
    code = next(c for w, c in BLOCKS if w.startswith("README") and "class HysteresisFuser" in c)
    line = next(ln for ln in readme.splitlines() if "my_fuser.py:HysteresisFuser" in ln)
    monkeypatch.chdir(tmp_path)
    Path("my_fuser.py").write_text(code)
    fuser = _run(code, data, tmp_path / "my_fuser.py")["HysteresisFuser"]()
    assert vars(fuser.associator).keys() >= {"gate", "method", "pose", "motion"}
    for key in ("gate", "method", "pose", "motion"):
        assert getattr(fuser.associator, key) == getattr(BayesFuser().associator, key), key
    args = shlex.split(line)
    assert args[0] == "dtsbench"
    assert main([*args[1:], "--data", data["path/to/kitti_tracking"], "--out", "out", "--no-progress", "--json"]) == 0
    totals = json.loads(Path("out/results.json").read_text())["totals"]
    assert {t["fuser"] for t in totals} == {"none", "bayes", "HysteresisFuser"}


def test_plugin_page_example_runs_through_evaluate(data, tmp_path, monkeypatch):
    code = next(c for w, c in BLOCKS if w.startswith("docs/plugins.md") and "class HysteresisFuser" in c)
    monkeypatch.chdir(tmp_path)
    Path("hyst.py").write_text(code)
    assert main(["evaluate", "--data", data["path/to/kitti_tracking"], "--segmenter", "oracle", "--fuser",
                 "none,hyst.py:HysteresisFuser", "--fuser-opt", "margin=0.3", "--out", "out", "--no-progress",
                 "--json"]) == 0
    records = json.loads(Path("out/results.json").read_text())["records"]
    assert {r["fuser"] for r in records} >= {"none"} and len(records) >= 2
