"""The projection baseline (``--segmenter projection``): a training-free segmenter.

- ``baseline``: ``ProjectionSegmenter``, the five steps from range image to class probabilities
- ``ground``: ground removal on the range image and the local ground-height map
- ``range_segments``: objects cut apart at range discontinuities
- ``segment_features``: per-segment sizes, heights above the ground and surface roughness
"""
