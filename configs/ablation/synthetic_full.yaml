# Full synthetic ablation (CPU, 2 cores, --jobs 2): does the temporal loss, and do the feature
# losses, help on the synthetic data as on KITTI in the paper?
#   featrecon ablate --suite configs/ablation/synthetic_full.yaml --out runs/ablation_full --jobs 2
# The real encoder (ResNet50-1by2, random init: no ImageNet weights offline) at 256x80, three seeds.
# As in the released code's train.sh (--weights), every row but the two baselines fine-tunes from
# its suite's trained baseline of the same seed: bilinear rows from Baseline, learnable rows from
# Baseline2, for 150 more iterations of its own objective (300 for the bilinear rows with a VO net,
# 450 for the learnable ones).
# Out-of-view pixels follow loss.out_of_view=live here, not the code's mean-colour fill (the
# default): at 150 iterations the fill's pull on the stereo pair's left margin (out-of-view taps cost
# |I - mean|, more than a far depth whose tap lands inside) decided Baseline's abs rel, measured at
# 450 iterations 0.57 with the fill against 0.36 with live. Re-run with the code's rule:
#   --set set+=loss.out_of_view=mean
# ImageNet Feat. runs only with local weights: --set artifacts.imagenet.path=W.pt
suite: synthetic_full
description: >-
  Every row of the paper's ablation on the synthetic renderer's data (6 sequences x 60 frames, 2 held out
  for testing), 256x80, ResNet50-1by2 from random init, batch 4. Baseline and Baseline2 train 150
  iterations; every other row fine-tunes from its baseline (same seed) for 150 iterations (300 for
  Temporal and Full-NYUv2, 450 for Temporal2 and Full-Depth, which train a VO net from scratch), as the released code's train.sh does. Out-of-view pixels compared with the live pixel at the same place
  (loss.out_of_view=live). 3 seeds. A small CPU budget: differences smaller than the seed
  spread are noise.
dataset: synthetic, 256x80
device: cpu
seeds: [0, 1, 2]
set:
  - data.width=256
  - data.height=80
  - data.synthetic.sequences=6
  - data.synthetic.frames=60
  - data.synthetic.test_sequences=2
  - data.num_workers=0
  - model.encoder=resnet50_1by2
  - train.batch_size=4
  - train.steps=150
  - train.schedule=none
  - train.log_every=5
  - train.ckpt_every=25
  - train.val_every=0
  - train.panel_every=0
  - loss.out_of_view=live
rows:
  baseline: {}
  # the VO net starts from scratch in the temporal rows: 300 fine-tuning iterations (measured with 150:
  # t_err 17-49 % per seed for Temporal, 15-39 % for Full-NYUv2)
  temporal: {init_from: baseline, set: [train.steps=300]}
  imagenet_feat: {weights: imagenet, init_from: baseline}
  kitti_feat: {weights: kitti_descriptor, init_from: baseline}
  nyuv2_feat: {weights: gt_descriptor, init_from: baseline}
  full_nyuv2: {weights: gt_descriptor, init_from: baseline, set: [train.steps=300]}
  baseline2: {}
  # the learnable-decoder VO rows: 450 (measured with 300: Temporal2 t_err 30.6 / 14.0 / 19.6 % per seed)
  temporal2: {init_from: baseline2, set: [train.steps=450]}
  depth_feat: {init_from: baseline2}
  full_depth: {init_from: baseline2, set: [train.steps=450]}
artifacts:
  imagenet:
    kind: file
    path: ""
    missing: needs ImageNet weights (feature.weights)
  # "NYUv2-style" ground truth: posed RGB-D rendered from other streets (seed 1) with true depth and poses
  gt_data: {kind: render_posed_rgbd, sequences: 4, frames: 40, width: 256, height: 80, seed: 1}
  gt_descriptor:
    kind: command
    command: train-descriptor
    data: gt_data
    args: [--format, posed_rgbd]
    output: latest.pt
    config: ../descriptor/ground_truth.yaml
    set: [descriptor.steps=200, descriptor.batch_size=4, train.val_every=100, train.ckpt_every=50,
          data.num_workers=0]
  # "KITTI Feat.": pseudo ground truth of the Temporal model (seed 0) over the training sequences
  pseudo_gt: {kind: pseudo_gt, row: temporal, seed: 0, batch_size: 8}
  kitti_descriptor:
    kind: command
    command: train-descriptor
    data: pseudo_gt
    args: [--format, kitti_pseudo]
    output: latest.pt
    config: ../descriptor/kitti_pseudo.yaml
    set: [descriptor.steps=200, descriptor.batch_size=4, descriptor.width=256, descriptor.height=80,
          descriptor.pixels=512, train.val_every=100, train.ckpt_every=50, data.num_workers=0]
eval:
  caps: [cap50, cap80]
  batch_size: 8
  vo: auto
  vo_lengths: [10, 20, 30, 40, 50]
  vo_step: 5
