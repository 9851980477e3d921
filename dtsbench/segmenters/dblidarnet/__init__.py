"""DBLiDARNet (``--segmenter dblidarnet``): the segmenter, the network, its checkpoints, the fast
CPU runner and its numba kernels, and the CPU backends timed and chosen (``backend="auto"``).
"""
