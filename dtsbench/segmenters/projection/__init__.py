"""The projection baseline (``--segmenter projection``), a training-free segmenter: ``baseline``
(``ProjectionSegmenter``), ``ground`` (ground removal, the ground-height map), ``range_segments``
(objects cut apart at range discontinuities), ``segment_features`` (sizes, heights, roughness).
"""
