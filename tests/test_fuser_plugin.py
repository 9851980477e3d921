"""The worked plugin example, installed the way pip installs it and run through `dtsbench evaluate`."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "fuser_plugin"


def _write_semantic_kitti(root: Path, n_frames: int = 3, n_points: int = 400) -> Path:
    """A tiny SemanticKITTI folder: a static scene (road + one car) seen by a sensor moving 0.5 m
    per scan along x, with poses and calibration."""
    seq = root / "sequences" / "00"
    (seq / "velodyne").mkdir(parents=True)
    (seq / "labels").mkdir()
    rng = np.random.default_rng(0)
    theta = rng.uniform(-np.pi, np.pi, n_points)
    r = rng.uniform(5, 30, n_points)
    world = np.stack([r * np.cos(theta), r * np.sin(theta), np.full(n_points, -1.7)], 1)
    car = np.abs(world[:, 1] - 5) < 1.0
    world[car, 2] = rng.uniform(-1.5, 0.0, car.sum())
    labels = np.where(car, 10, 40).astype(np.uint32)  # SemanticKITTI ids: 10 car, 40 road
    poses = []
    for i in range(n_frames):
        local = world - [0.5 * i, 0, 0]
        pts = np.concatenate([local, rng.uniform(0, 1, (n_points, 1))], 1).astype(np.float32)
        pts.tofile(seq / "velodyne" / f"{i:06d}.bin")
        labels.tofile(seq / "labels" / f"{i:06d}.label")
        poses.append(f"1 0 0 0 0 1 0 0 0 0 1 {0.5 * i}")  # camera-0 frame: z forward
    (seq / "poses.txt").write_text("\n".join(poses) + "\n")
    P = " ".join(["1", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1", "0"])
    tr = "0 -1 0 0 0 0 -1 0 1 0 0 0"  # velodyne (x fwd, y left, z up) -> camera (x right, y down, z fwd)
    (seq / "calib.txt").write_text("".join(f"P{k}: {P}\n" for k in range(4)) + f"Tr: {tr}\n")
    return root


def _cli(args, env_extra=None, cwd=None):
    env = dict(os.environ)
    env.update(env_extra or {})
    return subprocess.run([sys.executable, "-m", "dtsbench.cli", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=300)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The example package pip-installed into a folder of its own (from a copy, so no build files
    land in the repository); on PYTHONPATH, importlib.metadata finds its entry point there."""
    base = tmp_path_factory.mktemp("plugin")
    src = base / "src"
    shutil.copytree(EXAMPLE, src, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    target = base / "site"
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
         "--disable-pip-version-check", "--no-index", "--target", str(target), str(src)],
        capture_output=True, text=True, timeout=300,
    )
    if proc.returncode != 0:
        pytest.fail(f"pip could not install the example plugin:\n{proc.stderr}")
    assert (target / "dtsbench_hysteresis").is_dir()
    assert any(target.glob("dtsbench_hysteresis-*.dist-info/entry_points.txt"))
    return target


@pytest.mark.slow
def test_pip_installed_plugin_is_found_by_name_and_runs_through_evaluate(installed, tmp_path):
    data = _write_semantic_kitti(tmp_path / "data")
    out = tmp_path / "out"
    proc = _cli(["evaluate", "--data", str(data), "--segmenter", "oracle", "--fuser", "none,hysteresis",
                 "--fuser-opt", "hysteresis:margin=0.3", "--out", str(out), "--no-progress", "--json"],
                {"PYTHONPATH": str(installed)})
    assert proc.returncode == 0, proc.stderr
    results = json.loads((out / "results.json").read_text())
    text = json.dumps(results)
    assert "hysteresis" in text and "none" in text
    # the oracle's labels are right, and hysteresis keeps right labels right
    recs = [r for r in results["records"] if r.get("fuser") == "hysteresis"]
    assert recs and all(abs(v - 1.0) < 1e-9 for r in recs for v in r["iou"].values() if v is not None)


@pytest.mark.slow
def test_plugin_is_unknown_without_the_install(tmp_path):
    from importlib.metadata import entry_points

    if any(ep.name == "hysteresis" for ep in entry_points(group="dtsbench.fusers")):
        # a user who followed the README's `pip install examples/fuser_plugin`: there is no run
        # "without the install" in this environment (the other tests install it privately)
        pytest.skip("the example plugin is installed in this Python environment")
    data = _write_semantic_kitti(tmp_path / "data")
    proc = _cli(["evaluate", "--data", str(data), "--segmenter", "oracle", "--fuser", "hysteresis",
                 "--out", str(tmp_path / "out"), "--no-progress"])
    assert proc.returncode == 2
    assert "hysteresis" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow
def test_file_path_form_runs_the_same_class(tmp_path):
    data = _write_semantic_kitti(tmp_path / "data")
    spec = f"{EXAMPLE / 'dtsbench_hysteresis' / '__init__.py'}:HysteresisFuser"
    proc = _cli(["evaluate", "--data", str(data), "--segmenter", "oracle", "--fuser", spec,
                 "--out", str(tmp_path / "out"), "--no-progress", "--json"])
    assert proc.returncode == 0, proc.stderr
    assert "HysteresisFuser" in (tmp_path / "out" / "results.json").read_text()


@pytest.mark.slow
@pytest.mark.parametrize("fault, words", [
    ("raise RuntimeError('the filter diverged')", ["RuntimeError", "the filter diverged"]),
    ("return probs[:1]", ["shape"]),
])
def test_a_faulty_plugin_stops_the_run_with_one_line_naming_it(tmp_path, fault, words):
    data = _write_semantic_kitti(tmp_path / "data")
    plugin = tmp_path / "broken.py"
    plugin.write_text(
        "class Broken:\n"
        "    def reset(self):\n        self.n = 0\n"
        "    def update(self, scan, probs):\n"
        "        self.n += 1\n"
        "        if self.n < 2:\n            return probs\n"
        f"        {fault}\n"
    )
    proc = _cli(["evaluate", "--data", str(data), "--segmenter", "oracle", "--fuser", f"{plugin}:Broken",
                 "--out", str(tmp_path / "out"), "--no-progress"])
    assert proc.returncode == 2
    err = [line for line in proc.stderr.splitlines() if line.startswith("dtsbench: error:")]
    assert len(err) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "Broken" in err[0] and "update()" in err[0]
    assert all(w in err[0] for w in words), err[0]


def test_example_fuser_keeps_a_label_until_another_class_wins_by_the_margin():
    sys.path.insert(0, str(EXAMPLE))
    try:
        from dtsbench_hysteresis import HysteresisFuser
    finally:
        sys.path.remove(str(EXAMPLE))
    from dtsbench.scan import Scan

    pts = np.array([[10, 0, 0, 0], [0, 10, 0, 0]], np.float32)
    f = HysteresisFuser(margin=0.2)
    f.update(Scan(pts), np.array([[0.1, 0.9, 0, 0]] * 2, np.float32))
    close = f.update(Scan(pts), np.array([[0.5, 0.4, 0.1, 0], [0.75, 0.15, 0.1, 0]], np.float32))
    assert close.argmax(1).tolist() == [1, 0]  # 0.5 vs 0.4 + 0.2 keeps car; 0.75 vs 0.35 switches
