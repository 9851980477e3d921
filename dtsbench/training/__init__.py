"""Training DBLiDARNet: the run, its data and losses, several processes, pseudo-labels, calibration.

- ``config``: ``TrainConfig``, every choice of a run, read from YAML data and ``KEY=VALUE`` settings, and checked;
- ``data``: projected frames (``Examples``), the train / validation split, normalisation, batches with
  crops, mirroring, sensor augmentation and real masks;
- ``losses``: weighted cross-entropy, distillation, L2 on the convolutions, class weights;
- ``trainer``: the training loop (``train``) and a data set opened, projected and trained on (``train_on_dataset``);
- ``distributed``: the same run over several processes under torchrun (global batch, global BatchNorm);
- ``pseudo_labels``: a teacher agent's labels of unlabelled scans;
- ``calibration``: per-class logit offsets fitted on validation frames, folded into the bias.
"""
