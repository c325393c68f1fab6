# Quick ablation suite: every paper row on tiny synthetic data with a few steps (CPU, a few
# minutes; used by tests/test_ablation.py). Checks the machinery, not the science.
#   featrecon ablate --suite configs/ablation/synthetic_quick.yaml --out runs/ablation_quick
# ImageNet Feat. needs a local weights file: --set artifacts.imagenet.path=W.pt
suite: synthetic_quick
description: Every row of the paper's ablation on tiny synthetic data (96x32, resnet18, 1 step per run) - a smoke test.
dataset: synthetic, 96x32
device: cpu
seeds: [0]
set:
  - data.width=96
  - data.height=32
  - data.synthetic.sequences=3
  - data.synthetic.frames=6
  - data.synthetic.test_sequences=1
  - data.num_workers=0
  - model.encoder=resnet18
  - train.batch_size=2
  - train.steps=1
  - train.log_every=1
  - train.ckpt_every=1
  - train.val_every=0
  - train.panel_every=0
rows:
  baseline: {}
  temporal: {init_from: baseline}
  imagenet_feat: {weights: imagenet}
  kitti_feat: {weights: kitti_descriptor}
  nyuv2_feat: {weights: gt_descriptor}
  full_nyuv2: {weights: gt_descriptor}
  baseline2: {}
  temporal2: {}
  depth_feat: {}
  full_depth: {}
artifacts:
  imagenet:
    kind: file
    path: ""
    missing: needs ImageNet weights (feature.weights)
  gt_data: {kind: render_posed_rgbd, sequences: 2, frames: 4, width: 96, height: 32, seed: 1}
  gt_descriptor:
    kind: command
    command: train-descriptor
    data: gt_data
    args: [--format, posed_rgbd]
    output: latest.pt
    config: ../descriptor/ground_truth.yaml
    set: [descriptor.steps=1, descriptor.batch_size=2, descriptor.width=96, descriptor.height=32,
          descriptor.pixels=64, descriptor.hypotheses=8, train.val_every=0, train.log_every=1, data.num_workers=0]
  pseudo_gt: {kind: pseudo_gt, row: temporal, seed: 0, batch_size: 4}
  kitti_descriptor:
    kind: command
    command: train-descriptor
    data: pseudo_gt
    args: [--format, kitti_pseudo]
    output: latest.pt
    config: ../descriptor/kitti_pseudo.yaml
    set: [descriptor.steps=1, descriptor.batch_size=2, descriptor.width=96, descriptor.height=32,
          descriptor.pixels=64, descriptor.hypotheses=8, train.val_every=0, train.log_every=1, data.num_workers=0]
eval:
  caps: [cap50, cap80]
  set: [eval.grid_frames=0]   # no depth-grid PNG per run (time)
  batch_size: 4
  vo: auto
  vo_lengths: [2, 4]
  vo_step: 1
  collapse_abs_rel: 0  # one training step per run: every depth map is still the initial one
