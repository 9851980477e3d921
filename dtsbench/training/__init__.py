"""Training DBLiDARNet: ``config`` (``TrainConfig``, read and checked), ``data`` (projected frames,
split, normalisation, batches), ``losses``, ``trainer`` (``train``, ``train_on_dataset``),
``distributed`` (the same run under torchrun), ``pseudo_labels`` (a teacher's labels of
unlabelled scans) and ``calibration`` (per-class logit offsets folded into the bias).
"""
