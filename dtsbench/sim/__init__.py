"""The LiDAR simulator: procedural streets seen by an HDL-64E, written as KITTI tracking files with exact per-point
labels; ``BENCHMARKS`` names fixed sets of simulated sequences, generated into the cache on first use."""
from dtsbench.sim.benchmark import BENCHMARKS, DEFAULT_BENCHMARK, benchmark_path
from dtsbench.sim.writer import SequenceSimulator, simulate, write_sequence

__all__ = ["BENCHMARKS", "DEFAULT_BENCHMARK", "benchmark_path", "SequenceSimulator", "simulate", "write_sequence"]
