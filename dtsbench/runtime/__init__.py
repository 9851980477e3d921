"""What a run needs of the machine it runs on: threads, progress bars, atomic writes, the kernels' cache."""
