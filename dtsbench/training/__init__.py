"""Training DBLiDARNet: config, data, losses, the loop (``trainer``), torchrun, pseudo-labels, calibration."""
