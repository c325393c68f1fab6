# Descriptor from PSEUDO ground truth (the paper's "KITTI Feat."): depth and poses predicted
# by the Temporal model, written by `featrecon export-pseudo-gt` (recipe:
# configs/recipes/kitti_feat.md). Trained at the resolution the feature loss uses
# (608x160, the released code's feature net input).
# Use: featrecon train-descriptor --config configs/descriptor/kitti_pseudo.yaml \
#        --format kitti_pseudo --data-root runs/pseudo_gt --out runs/desc_kitti
descriptor:
  format: kitti_pseudo
  steps: 40000
  batch_size: 8
  lr: 1.0e-3
  width: 608
  height: 160
  hypotheses: 32
  pixels: 1024
  min_offset_px: 3.0
  temperature: 0.1
  levels: [0, 1, 2]
  seed: 0
train:
  log_every: 20
  ckpt_every: 1000
  val_every: 1000
data:
  num_workers: 4
