# Full synthetic ablation (CPU, about 25 minutes with --jobs 2 on 2 cores, measured; it took over an
# hour before denormal floats were flushed): does the temporal loss,
# and do the feature losses, help on the synthetic data as on KITTI in the paper?
#   featrecon ablate --suite configs/ablation/synthetic_full.yaml --out runs/ablation_full --jobs 2
# The real encoder (ResNet50-1by2, random init: no ImageNet weights offline) at 256x80, two seeds.
# ImageNet Feat. runs only with local weights: --set artifacts.imagenet.path=W.pt
suite: synthetic_full
description: >-
  Every row of the paper's ablation on the synthetic renderer's data (6 sequences x 60 frames, 2 held out
  for testing), 256x80, ResNet50-1by2 from random init, batch 4, 150 iterations per run (Temporal rows
  fine-tuned/trained as in the paper's protocol where noted), 2 seeds. A small CPU budget: differences
  smaller than the seed std are noise.
dataset: synthetic, 256x80
device: cpu
seeds: [0, 1]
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
rows:
  baseline: {}
  # the paper fine-tunes Temporal from Baseline (at a lower rate); here +75 iterations at 1e-3
  temporal: {init_from: baseline, set: [train.steps=75]}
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
  # "NYUv2-style" ground truth: posed RGB-D rendered from other streets (seed 1) with true depth and poses
  gt_data: {kind: render_posed_rgbd, sequences: 4, frames: 40, width: 256, height: 80, seed: 1}
  gt_descriptor:
    kind: descriptor
    data: gt_data
    format: posed_rgbd
    config: ../descriptor/ground_truth.yaml
    set: [descriptor.steps=200, descriptor.batch_size=4, train.val_every=100, train.ckpt_every=50,
          data.num_workers=0]
  # "KITTI Feat.": pseudo ground truth of the Temporal model (seed 0) over the training sequences
  pseudo_gt: {kind: pseudo_gt, row: temporal, seed: 0, batch_size: 8}
  kitti_descriptor:
    kind: descriptor
    data: pseudo_gt
    format: kitti_pseudo
    config: ../descriptor/kitti_pseudo.yaml
    set: [descriptor.steps=200, descriptor.batch_size=4, descriptor.width=256, descriptor.height=80,
          descriptor.pixels=512, train.val_every=100, train.ckpt_every=50, data.num_workers=0]
eval:
  caps: [cap50, cap80]
  batch_size: 8
  vo: auto
  vo_lengths: [10, 20, 30, 40, 50]
  vo_step: 5
