"""``dtsbench render`` and ``dtsbench evaluate --clock stream --figures`` end to end on a tiny data set."""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from dtsbench.cli import main

CONSTANT_FUSER = '''
import numpy as np

class Constant:
    """Says "car" everywhere: a fuser that is wrong on purpose."""

    def __init__(self, label=1):
        self.label = int(label)

    def reset(self):
        pass

    def update(self, scan, probs):
        out = np.zeros_like(probs)
        out[:, self.label] = 1.0
        return out
'''


def write_tiny_semantic_kitti(root: Path, frames: int = 8, seed: int = 0) -> Path:
    """A static street seen by a sensor driving 0.5 m per scan: road, a parked car, a pedestrian."""
    rng = np.random.default_rng(seed)
    road = np.c_[rng.uniform(2, 40, 2500), rng.uniform(-8, 8, 2500), np.full(2500, -1.7)]
    car = np.c_[rng.uniform(14, 18, 600), rng.uniform(2, 3.8, 600), rng.uniform(-1.6, -0.2, 600)]
    ped = np.c_[rng.uniform(20, 20.5, 150), rng.uniform(-3, -2.5, 150), rng.uniform(-1.6, 0.1, 150)]
    world = np.vstack([road, car, ped])
    raw = np.r_[np.full(2500, 40), np.full(600, 10), np.full(150, 30)].astype(np.uint32)
    folder = root / "sequences" / "00"
    (folder / "velodyne").mkdir(parents=True)
    (folder / "labels").mkdir()
    (folder / "calib.txt").write_text("Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    (folder / "poses.txt").write_text("".join(f"1 0 0 {0.5 * f} 0 1 0 0 0 0 1 0\n" for f in range(frames)))
    for f in range(frames):
        xyz = world - np.array([0.5 * f, 0, 0])
        pts = np.c_[xyz, rng.random(len(xyz))].astype("<f4")
        pts.tofile(folder / "velodyne" / f"{f:06d}.bin")
        raw.astype("<u4").tofile(folder / "labels" / f"{f:06d}.label")
    return root


@pytest.fixture
def tiny(tmp_path):
    return write_tiny_semantic_kitti(tmp_path / "data")


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_render_writes_the_strip_and_the_bev(tiny, tmp_path):
    plugin = tmp_path / "constant.py"
    plugin.write_text(CONSTANT_FUSER)
    out = tmp_path / "figs"
    rc = main(["render", str(tiny), "--classes", "objects", "--segmenter", "oracle",
               "--fuser", f"none,{plugin}:Constant", "--frames", "2:5", "--warmup", "2", "--out", str(out)])
    assert rc == 0
    strip, bev = out / "strip.png", out / "bev.png"
    # 3 scans as rows, columns ground truth / segmenter / fused Constant (plots.figure_strip's
    # layout: 0.9 in of row labels, 0.12 in between panels, 0.8 in of titles, 0.45 in of legend)
    w, h = png_size(strip)
    panel_w, panel_h = (w / 100 - 0.9 - 0.1 - 2 * 0.12) / 3, (h / 100 - 0.8 - 0.45) / 3 - 0.3
    assert panel_w > 1.0 and 0.2 < panel_h < panel_w
    assert strip.stat().st_size > 5_000 and bev.stat().st_size > 5_000
    w, h = png_size(bev)
    assert h == 550 and w > 800


def test_render_refuses_bad_frames(tiny, tmp_path, capsys):
    assert main(["render", str(tiny), "--classes", "objects", "--segmenter", "oracle", "--fuser", "none",
                 "--frames", "5:2", "--out", str(tmp_path)]) == 2
    assert "dtsbench: error: --frames '5:2'" in capsys.readouterr().err
    assert main(["render", str(tiny), "--classes", "objects", "--segmenter", "oracle", "--fuser", "none",
                 "--frames", "50:52", "--out", str(tmp_path)]) == 2
    assert "has 8 scans" in capsys.readouterr().err


def _records(out: Path) -> dict:
    res = json.loads((out / "results.json").read_text())
    return {(r["sequence"], r["fuser"]): r for r in res["records"] + res["totals"]}


@pytest.mark.slow
def test_evaluate_stream_clock_consistency_and_figures(tiny, tmp_path, capsys):
    plugin = tmp_path / "constant.py"
    plugin.write_text(CONSTANT_FUSER)
    fusers = f"none,{plugin}:Constant"
    base = ["evaluate", "--data", str(tiny), "--classes", "objects", "--segmenter", "oracle",
            "--fuser", fusers, "--clock", "stream", "--no-progress"]
    fast, slow, again = tmp_path / "fast", tmp_path / "slow", tmp_path / "again"
    assert main(base + ["--stage-ms", "segment=60,fuse=5", "--out", str(fast), "--figures"]) == 0
    text = capsys.readouterr().out
    assert "Temporal consistency" in text and "stream mIoU" in text
    assert main(base + ["--stage-ms", "segment=250", "--out", str(slow)]) == 0
    assert main(base + ["--stage-ms", "segment=250", "--out", str(again)]) == 0
    f, s, a = _records(fast), _records(slow), _records(again)
    oracle = f[("total", "none")]
    assert oracle["miou"] == 1.0 and oracle["streaming"]["stream_miou"] == 1.0
    assert oracle["consistency"]["flip_rate"] == 0.0 and oracle["consistency"]["vc5"] == 1.0
    assert f[("total", "Constant")]["consistency"]["flip_rate"] == 0.0  # constant labels never flip
    assert s[("total", "none")]["streaming"]["stream_miou"] < 0.9
    assert s[("total", "none")]["streaming"] == a[("total", "none")]["streaming"]  # exactly reproducible
    assert s[("total", "none")]["streaming"]["stream_latency_ms"] == 250.0
    for name in ("strip.png", "bev.png", "consistency.png", "iou.png"):
        assert (fast / name).stat().st_size > 5_000, name


def test_evaluate_refuses_bad_stream_options(tiny, tmp_path, capsys):
    base = ["evaluate", "--data", str(tiny), "--classes", "objects", "--segmenter", "oracle", "--no-progress",
            "--out", str(tmp_path / "o")]
    assert main(base + ["--clock", "sometimes"]) == 2
    assert "--clock 'sometimes'" in capsys.readouterr().err
    assert main(base + ["--clock", "stream", "--stage-ms", "segment:5"]) == 2
    assert "STAGE=MILLISECONDS" in capsys.readouterr().err
    assert main(base + ["--clock", "stream", "--speed", "0", "--stage-ms", "segment=5"]) == 2
    assert "--speed" in capsys.readouterr().err
