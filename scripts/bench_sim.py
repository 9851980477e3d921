"""Time the simulator: one scan (scene build, ray cast, labels) and a whole written sequence.

    python scripts/bench_sim.py [--frames 100] [--repeats 20] [--seed 0]

Prints medians over ``--repeats`` frames of each stage of one frame, then the wall time of
writing one ``--frames`` sequence to a temporary folder (files included), and its size.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100, help="frames of the written sequence")
    ap.add_argument("--repeats", type=int, default=20, help="frames timed stage by stage")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from dtsbench.sim import kitti_format as K
    from dtsbench.sim.writer import SequenceSimulator, sequence_seed, write_sequence

    sim = SequenceSimulator(sequence_seed(args.seed, 0), frames=max(args.repeats, 2))
    sim.frame(0)  # warm up (open3d import, ray tensor)
    import open3d as o3d

    stages = {"scene geometry": [], "open3d BVH + cast alone": [], "ray cast + sensor model": [],
              "fov + labels": [], "whole frame": []}
    cpu, cast_cpu = [], []
    npts = []
    for i in range(1, args.repeats):
        t = i * 0.1
        c0 = time.process_time()
        t0 = time.perf_counter()
        geo = sim.scene.frame(t)
        pose = sim.scene.sensor_pose(t)
        t1 = time.perf_counter()
        sweep = sim.lidar.scan(geo.soup, pose, sim.rng)
        t2 = time.perf_counter()
        fov = K.camera_fov(sweep.points)
        sim._labels(i, geo, pose, sweep, fov)
        t3 = time.perf_counter()
        cpu.append(time.process_time() - c0)
        # The ray cast alone (Embree builds its BVH lazily, inside the first cast).
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(geo.soup.vertices), o3d.core.Tensor(geo.soup.triangles))
        c4, t4 = time.process_time(), time.perf_counter()
        scene.cast_rays(sim.lidar._rays)
        stages["open3d BVH + cast alone"].append(time.perf_counter() - t4)
        cast_cpu.append(time.process_time() - c4)
        stages["scene geometry"].append(t1 - t0)
        stages["ray cast + sensor model"].append(t2 - t1)
        stages["fov + labels"].append(t3 - t2)
        stages["whole frame"].append(t3 - t0)
        npts.append(len(sweep.points))
    print(f"one frame, median of {args.repeats - 1} (triangles {len(geo.soup.triangles):,}, points {int(np.median(npts)):,}):")
    for k, v in stages.items():
        print(f"  {k:26s} {1e3 * statistics.median(v):7.1f} ms")
    print(f"  {'CPU time of a frame':26s} {1e3 * statistics.median(cpu):7.1f} ms (all threads; cast alone "
          f"{1e3 * statistics.median(cast_cpu):.1f} ms)")

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        write_sequence(tmp, "0000", sequence_seed(args.seed, 0), args.frames)
        dt = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in Path(tmp).rglob("*") if p.is_file())
    print(f"sequence of {args.frames} frames written in {dt:.1f} s ({1e3 * dt / args.frames:.0f} ms/frame), "
          f"{size / 1e6:.0f} MB on disk")


if __name__ == "__main__":
    main()
