"""Segmenters: a scan in, per-point class probabilities out (protocol: ``base``)."""
