"""Segmenters: a scan in, per-point class probabilities out (see ``base.Segmenter``)."""
