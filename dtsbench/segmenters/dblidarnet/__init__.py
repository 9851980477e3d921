"""DBLiDARNet (``--segmenter dblidarnet``): the segmenter, the network, its checkpoints, its CPU runners."""
