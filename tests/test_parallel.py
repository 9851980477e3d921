"""``evaluate --workers N`` on Ray (dtsbench.evaluation.cluster): the records equal a serial run's, in the
same order; resume per finished sequence; a worker that dies is retried once, then the run stops
naming the sequence with the finished ones kept; ``--workers 1`` starts no Ray at all."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from dtsbench.errors import DtsbenchError
from dtsbench.evaluation.evaluate import evaluate
from dtsbench.evaluation.plan import parse_workers
from dtsbench.runtime.threads import usable_cores

from toydata_benchmark import write_semantic_kitti

ray = pytest.importorskip("ray", reason="optional group scale (ray) not installed")

# A fuser plugin loaded by path (so that the Ray workers load it too) that logs every scan to
# fused.log beside it and, as ctl.json beside it says (read per scan: the workers were started
# before the test set anything), fails in one sequence: {"raise": SEQ} raises there, {"die": SEQ}
# kills its worker process there ({"once": FILE}: only while FILE is absent).
FUSER = '''
import json, os

HERE = os.path.dirname(os.path.abspath(__file__))

class Flaky:
    def reset(self):
        pass
    def update(self, scan, probs):
        with open(os.path.join(HERE, "fused.log"), "a") as fh:
            fh.write(f"{scan.sequence} {scan.frame}\\n")
        ctl = os.path.join(HERE, "ctl.json")
        ctl = json.load(open(ctl)) if os.path.exists(ctl) else {}
        if ctl.get("raise") == scan.sequence:
            raise ValueError("flaky fuser fails on purpose")
        if ctl.get("die") == scan.sequence:
            once = ctl.get("once")
            if not once or not os.path.exists(once):
                if once:
                    open(once, "w").close()
                os._exit(1)
        return probs
'''


def _strip(records):
    drop = {"timings_ms", "timings_mean_ms", "scans_per_s"}
    return [{k: v for k, v in r.items() if k not in drop} for r in records]


def test_parse_workers():
    assert parse_workers("1") == 1 and parse_workers(None) == 1 and parse_workers("3") == 3
    assert parse_workers("auto") is None and parse_workers("0") is None
    assert usable_cores() >= 1
    for bad in ("-1", "two"):
        with pytest.raises(DtsbenchError, match="--workers"):
            parse_workers(bad)


def test_one_worker_starts_no_ray(tmp_path):
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=2, n_frames=2, n_points=100, seed=1)
    code = ("import sys; from dtsbench.evaluation.evaluate import evaluate; "
            f"evaluate({str(root)!r}, segmenter='oracle', fusers='none,bayes', progress=False, workers=1); "
            "print('ray' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "False"


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance for this module: 2 CPUs, no dashboard (RaySession uses it)."""
    started = not ray.is_initialized()
    if started:
        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    yield ray
    if started:
        ray.shutdown()


@pytest.fixture
def flaky(tmp_path):
    """(fusers, log, ctl): the fusers with the Flaky plugin, its log, ctl(**settings)."""
    plugin = tmp_path / "flaky_fuser.py"
    plugin.write_text(FUSER)

    def ctl(**settings):
        (tmp_path / "ctl.json").write_text(json.dumps(settings))

    return f"none,bayes,{plugin}:Flaky", tmp_path / "fused.log", ctl


def _seen(log):
    return sorted(line for line in log.read_text().splitlines() if line) if log.exists() else []


@pytest.mark.slow
def test_workers_equal_serial_then_resume_after_a_failure(tmp_path, local_ray, flaky):
    fusers, log, ctl = flaky
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=3, n_frames=4, n_points=300, seed=3)
    kw = dict(segmenter="oracle", fusers=fusers, progress=False, figure=False, command="t")
    serial = evaluate(root, out=tmp_path / "serial", **kw)
    assert "ray" not in json.dumps(serial)

    # sequence 02 fails inside its task: the run stops with that error, 00 and 01 are kept
    log.write_text("")
    out = tmp_path / "par"
    ctl(**{"raise": "02"})
    with pytest.raises(DtsbenchError, match="flaky fuser fails on purpose"):
        evaluate(root, out=out, workers=2, **kw)
    kept = json.loads((out / "results.json").read_text())
    assert kept["complete"] is False
    assert {r["sequence"] for r in kept["records"]} <= {"00", "01"}
    done = {r["sequence"] for r in kept["records"]}

    # the rerun computes only what had not finished, whichever worker ran the rest
    ctl()
    log.write_text("")
    resumed = evaluate(root, out=out, workers=2, **kw)
    assert not [line for line in _seen(log) if line.split()[0] in done]
    assert [r["sequence"] for r in resumed] == [r["sequence"] for r in serial]
    assert _strip(resumed) == _strip(serial)
    ref = json.loads((tmp_path / "serial" / "results.json").read_text())
    got = json.loads((out / "results.json").read_text())
    assert got["complete"] is True and list(got["scan_timings_ms"]) == list(ref["scan_timings_ms"])
    assert _strip(got["records"]) == _strip(ref["records"]) and _strip(got["totals"]) == _strip(ref["totals"])


@pytest.mark.slow
def test_a_worker_that_dies_is_retried_once_then_the_run_stops(tmp_path, local_ray, flaky):
    fusers, log, ctl = flaky
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=2, n_frames=3, n_points=200, seed=5)
    kw = dict(segmenter="oracle", fusers=fusers, progress=False, figure=False, command="t")
    serial = evaluate(root, **kw)

    # dies once in 01: retried, and the results are those of a serial run
    ctl(die="01", once=str(tmp_path / "died"))
    assert _strip(evaluate(root, out=tmp_path / "once", workers=2, **kw)) == _strip(serial)
    assert (tmp_path / "died").exists()

    # dies every time in 01: one error naming the sequence; 00 stays in results.json
    ctl(die="01")
    out = tmp_path / "twice"
    with pytest.raises(DtsbenchError, match=r"^sequence 01: its Ray worker died twice"):
        evaluate(root, out=out, workers=2, **kw)
    kept = json.loads((out / "results.json").read_text())
    assert {r["sequence"] for r in kept["records"]} == {"00"}


@pytest.mark.slow
def test_bad_data_in_a_task_stops_the_run_with_its_one_line(tmp_path, local_ray):
    """A reader's DataError inside a worker reaches the driver as the same one line (DataError
    does not unpickle from its args: the task hands it over as a plain DtsbenchError)."""
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=2, n_frames=2, n_points=100, seed=2)
    label = root / "sequences" / "01" / "labels" / "000001.label"
    label.write_bytes(label.read_bytes()[:-4])  # one label short
    with pytest.raises(DtsbenchError) as serial:
        evaluate(root, segmenter="oracle", fusers="none", progress=False)
    with pytest.raises(DtsbenchError) as par:
        evaluate(root, segmenter="oracle", fusers="none", progress=False, workers=2)
    assert str(par.value) == str(serial.value) and "000001.label" in str(par.value)


@pytest.mark.slow
def test_cli_workers_2_same_tables_as_workers_1(tmp_path):
    """The CLI end to end on a fresh local Ray instance (with the consistency scorer every
    evaluate runs): the same results.json records as --workers 1, and one progress bar."""
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=2, n_frames=3, n_points=200, seed=7)
    base = [sys.executable, "-m", "dtsbench.cli", "evaluate", "--data", str(root), "--segmenter", "oracle",
            "--fuser", "none,bayes", "--json"]
    p1 = subprocess.run([*base, "--out", str(tmp_path / "w1"), "--no-progress"],
                        capture_output=True, text=True, timeout=300)
    assert p1.returncode == 0, p1.stderr
    p2 = subprocess.run([*base, "--out", str(tmp_path / "w2"), "--workers", "2", "--progress"],
                        capture_output=True, text=True, timeout=300)
    assert p2.returncode == 0, p2.stderr
    assert _strip(json.loads(p2.stdout)) == _strip(json.loads(p1.stdout))
    assert "starting a local Ray instance with 2 single-threaded workers" in p2.stderr
    assert "all sequences" in p2.stderr and "sequence 00" not in p2.stderr

    bad = subprocess.run([*base, "--out", str(tmp_path / "w3"), "--workers", "two"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.strip().splitlines()[-1].startswith("dtsbench: error: --workers")


@pytest.mark.slow
def test_bench_workers_cli_one_run_side_by_side(tmp_path):
    """``dtsbench bench --workers 1,2``: scans/s per count and the scaling factor in one run, the
    records of both counts identical, the JSON with date, machine and load (not a timed test:
    no speed is asserted)."""
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=2, n_frames=3, n_points=200, seed=9)
    save = tmp_path / "scaling.json"
    p = subprocess.run([sys.executable, "-m", "dtsbench.cli", "bench", "--data", str(root), "--segmenter", "oracle",
                        "--fuser", "none,bayes", "--workers", "1,2", "--max-frames", "3", "--save", str(save)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "scaling" in p.stdout and "identical records" in p.stdout
    r = json.loads(save.read_text())
    assert [w["workers"] for w in r["workers"]] == [1, 2] and r["identical"] is True
    assert all(w["scans"] == 6 and w["scans_per_s"] > 0 for w in r["workers"])
    assert r["workers"][0]["scaling"] == 1.0 and r["workers"][1]["ray_start_s"] > 0
    assert r["date"] and r["machine_before"]["usable_cores"] >= 1 and len(r["machine_before"]["load_1_5_15"]) == 3


@pytest.mark.slow
def test_local_workers_run_at_the_callers_priority():
    """Ray nices its workers by 15 unless told: beside a busy process at the normal priority they
    got 3-4 % of a core each (an evaluate beside two training runs, 2026-12-18). The local
    instance's workers must have the niceness of the process that started them (here 3)."""
    code = ("import os\n"
            "from dtsbench.evaluation.cluster import RaySession\n"
            "with RaySession(num_cpus=1) as ray:\n"
            "    f = ray.remote(lambda: os.nice(0))\n"
            "    print('worker', ray.get(f.remote()), 'driver', os.nice(0))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       preexec_fn=lambda: os.nice(3))
    assert p.returncode == 0, p.stderr
    assert p.stdout.split()[-4:] == ["worker", "3", "driver", "3"], p.stdout


def test_auto_workers_run_here_when_a_local_ray_does_not_start(tmp_path, monkeypatch, capsys):
    """--workers auto on a busy machine: Ray's start-up timed out (a bare Exception from ray.init,
    seen 2026-12-18 under load 5 on 2 cores) and the run ended in a traceback. Now the sequences
    run in this process, said in one line, with the records of --workers 1."""
    from dtsbench.evaluation.plan import Plan

    root = write_semantic_kitti(tmp_path / "sk", n_seqs=2, n_frames=3, n_points=200, seed=4)
    want = evaluate(str(root), segmenter="oracle", fusers="none,bayes", progress=False, workers=1)

    def timed_out(*a, **k):
        raise Exception("The current node timed out during startup.")

    monkeypatch.setattr("dtsbench.evaluation.evaluate.make_plan",
                        lambda workers, address=None, **k: Plan("ray", 2, 1, address))
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", timed_out)
    got = evaluate(str(root), segmenter="oracle", fusers="none,bayes", progress=False, workers=None,
                   out=tmp_path / "out")
    assert _strip(got) == _strip(want)
    err = capsys.readouterr().err
    assert "cannot start or join a local Ray instance: The current node timed out during startup." in err
    assert "running the sequences in this process instead" in err
    assert json.loads((tmp_path / "out" / "results.json").read_text())["complete"] is True
    # a cluster the user named is not replaced by this process: one line, no fallback
    with pytest.raises(DtsbenchError, match="cannot start or join the Ray cluster at 1.2.3.4:6379"):
        evaluate(str(root), segmenter="oracle", fusers="none", progress=False, workers=None,
                 ray_address="1.2.3.4:6379")
