"""Segmenters: a scan in, per-point class probabilities out (see ``base.Segmenter``).

- ``base``: the Segmenter protocol
- ``oracle``: the ground truth as one-hot probabilities (a diagnostic)
- ``dblidarnet``: the paper's network, its checkpoints and its CPU runners
- ``projection``: the training-free baseline from range-image geometry and object sizes
"""
