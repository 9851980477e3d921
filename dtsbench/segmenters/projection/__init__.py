"""The projection baseline (``--segmenter projection``), a training-free segmenter (``baseline``)."""
