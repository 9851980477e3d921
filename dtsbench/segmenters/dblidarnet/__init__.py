"""DBLiDARNet (``--segmenter dblidarnet``): the network, its checkpoints and its CPU inference.

- ``segmenter``: ``DBLiDARNetSegmenter``, a checkpoint as a per-scan segmenter
- ``net``: the network as a PyTorch module, its configuration and the ablation presets
- ``checkpoint``: reading, checking and writing checkpoint files
- ``fast``: the fast CPU runner (channels-last dense-block buffers, folded BatchNorm)
- ``kernels``: the fast runner's numba kernels (``backend="fast-numba"``)
- ``speed``: the CPU backends timed side by side
- ``backend``: ``backend="auto"``, the fastest CPU backend chosen by measurement and remembered
- ``bn_adapt``: test-time adaptation of the BatchNorm statistics (``adapt="bn"``)
"""
