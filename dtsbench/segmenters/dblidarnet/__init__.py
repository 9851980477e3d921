"""DBLiDARNet (``--segmenter dblidarnet``): ``segmenter`` (a checkpoint as a per-scan segmenter),
``net`` (the PyTorch module, its configuration and ablation presets), ``checkpoint`` (its files),
``fast`` and ``kernels`` (the fast CPU runner and its numba kernels), ``speed`` (the CPU backends
timed side by side) and ``backend`` (``backend="auto"``: the fastest, measured and remembered).
"""
