# The last training stage of the shipped weights, dblidarnet-sim-v2-real-kitti-tracking.pt
# (MODEL_CARD.md, "How it was made", step 4): 600 steps on the sim-v2 train split and the
# teacher's pseudo-labels of 10 unlabelled real KITTI scans, anchored to the sim-only weights.
# Run from the repository root (INIT: round 3's pick, sha256 58549e20..., the model card's
# step 3; ../shared/data holds the unlabelled scans):
#
#   dtsbench train --benchmark sim-v2 --unlabelled ../shared/data/semantickitti \
#     --unlabelled ../shared/data/kitti-raw-2011_09_26-unlabelled \
#     --config baselines/weights/recipes/sim-v2-real-finetune.yaml \
#     --resume INIT.pt --out run.pt --best-out best.pt
#   dtsbench calibrate best.pt --class-mix trained --out dblidarnet-sim-v2-real-kitti-tracking.pt
#
# TrainConfig fields (dtsbench.training.config); a path here is relative to this file's folder.
view: kitti-tracking
preset: dblidarnet
steps: 600
batch_size: 2
lr: 1.0e-5
l2: 5.0e-4
class_weights: inverse-sqrt
crop_width: 96
object_crop_prob: 0.5
flip: true
dropout: 0.2
max_val_frames: 100
seed: 62
checkpoint_every: 200
val_every: 150
lr_drop_at: 0.7
lr_drop_factor: 0.1
threads: 1
augment: true
teacher: projection+bayes
real_share: 0.3
yaw_views: 16
real_masks: 0.7
weight_ema: 0.996
distill: ../dblidarnet-sim-v2-kitti-tracking.pt
distill_weight: 1.0
