"""The LiDAR simulator: a procedural street (scene.py), an HDL-64E (sensor.py), and a writer of
KITTI tracking files with exact per-point labels (writer.py); benchmark.py names fixed sets of
simulated sequences that are generated into the cache on first use."""
from dtsbench.sim.benchmark import BENCHMARKS, DEFAULT_BENCHMARK, benchmark_path
from dtsbench.sim.writer import SequenceSimulator, simulate, write_sequence

__all__ = ["BENCHMARKS", "DEFAULT_BENCHMARK", "benchmark_path", "SequenceSimulator", "simulate", "write_sequence"]
