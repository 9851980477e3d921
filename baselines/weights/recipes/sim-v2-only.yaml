# The first stage of the shipped weights: dblidarnet-sim-v2-kitti-tracking.pt, trained on the
# simulator only (MODEL_CARD-sim-v2-only.md). Run from the repository root:
#
#   python scripts/train_shipped.py [--resume]
#
# which trains on the sim-v2 train split, validating on the tail of its sequences as the recorded
# run did (8,899 steps in about 198 min on one CPU thread over two sessions; 125 minutes each).
# TrainConfig fields (dtsbench.training.config); the same file works as `dtsbench train --config`.
view: kitti-tracking
preset: dblidarnet
epochs: 1000
max_minutes: 125
batch_size: 2
lr: 1.0e-3
l2: 5.0e-4
class_weights: inverse-sqrt
crop_width: 96
object_crop_prob: 0.75
flip: true
dropout: 0.2
val_fraction: 0.1
max_val_frames: 24
seed: 0
checkpoint_every: 100
val_every: 250
lr_drop_at: 0.8
lr_drop_factor: 0.1
threads: 1
device: cpu
augment: false
