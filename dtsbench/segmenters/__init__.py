"""Segmenters: a scan in, per-point class probabilities out: the protocol (``base``), the ground
truth as a diagnostic (``oracle``), the paper's network (``dblidarnet``) and the training-free
baseline (``projection``).
"""
