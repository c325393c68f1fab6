# The paper's ablation on KITTI raw (Eigen split), for a GPU machine. Settings of the released code
# (experiments/*/solver.prototxt, train.prototxt and train.sh of Huangying-Zhan/Depth-VO-Feat):
# 608x160; every row, Temporal included, Adam 1e-3 (0.9, 0.999, 1e-8), weight decay 1e-4, x0.1
# every 80k iterations, 200k iterations (experiments/depth, depth_odometry, depth_feature and
# depth_odometry_feature/solver.prototxt all say so); batch 15 stereo-only, 10 with the temporal
# loss, 8 with a feature loss (their train.prototxt). Starting models (train.sh --weights): the
# Temporal and Feat. rows start from their stereo model (depth_odometry/train.sh and
# depth_feature/train.sh: snapshots/depth/train_iter_200000.caffemodel); the Full rows start from
# the Temporal model (the --weights line of depth_odometry_feature/train.sh, commented out in the
# file as released, names snapshots/depth_odometry/train_iter_200000.caffemodel), so Full-NYUv2
# starts from Temporal and, by analogy, Full-Depth from Temporal2. Each row's paired comparison is
# with the row it starts from.
#   featrecon ablate --suite configs/ablation/kitti_eigen.yaml --out runs/ablation_kitti \
#       --set data_root=/data/kitti_raw --set eval.split_file=/data/eigen_test_files.txt \
#       --set artifacts.imagenet.path=/weights/resnet50_1by2.pt \
#       --set artifacts.nyuv2_data.path=/data/nyuv2_tum
# or one (row, seed) per cluster job: see OUT/commands.txt. No VO evaluation: KITTI raw has no
# ground-truth poses (use kitti_odometry for the VO rows).
suite: kitti_eigen
description: The paper's ablation (Zhan et al. 2018, Table 2) on KITTI raw, Eigen split, released-code schedule.
dataset: KITTI raw, Eigen split, 608x160
device: cuda
data_root: /data/kitti_raw
seeds: [0]
set:
  - data.dataset=kitti_raw
  - data.width=608
  - data.height=160
  - data.num_workers=8
  - model.encoder=resnet50_1by2
  - train.lr=1e-3
  - train.weight_decay=1e-4
  - train.schedule=step
  - train.lr_step=80000
  - train.lr_gamma=0.1
  - train.steps=200000
  - train.batch_size=15
  - train.ckpt_every=5000
  - train.val_every=5000
  - train.panel_every=5000
  - train.log_every=50
rows:
  baseline: {}
  # Temporal at the suite's solver (1e-3, 200k, x0.1 every 80k), as experiments/depth_odometry/solver.prototxt
  temporal: {init_from: baseline, set: [train.batch_size=10]}
  # the feature rows start from Baseline as the released code's experiments/depth_feature/train.sh does
  imagenet_feat: {weights: imagenet, init_from: baseline, set: [train.batch_size=8]}
  kitti_feat: {weights: kitti_descriptor, init_from: baseline, set: [train.batch_size=8]}
  nyuv2_feat: {weights: gt_descriptor, init_from: baseline, set: [train.batch_size=8]}
  # the Full rows start from the Temporal model, as experiments/depth_odometry_feature/train.sh
  full_nyuv2: {weights: gt_descriptor, init_from: temporal, set: [train.batch_size=8]}
  baseline2: {}
  temporal2: {init_from: baseline2, set: [train.batch_size=10]}
  depth_feat: {init_from: baseline2, set: [train.batch_size=8]}
  full_depth: {init_from: temporal2, set: [train.batch_size=8]}
artifacts:
  imagenet:
    kind: file
    path: ""
    missing: needs ImageNet weights (feature.weights)
  nyuv2_data:
    kind: file
    path: ""
    missing: needs NYUv2/TUM-style posed RGB-D data (artifacts.nyuv2_data.path) for the NYUv2 descriptor
  gt_descriptor:
    kind: command
    command: train-descriptor
    data: nyuv2_data
    args: [--format, tum]
    output: latest.pt
    config: ../descriptor/ground_truth.yaml
    set: [descriptor.width=320, descriptor.height=240, descriptor.steps=40000, data.num_workers=8]
  pseudo_gt: {kind: pseudo_gt, row: temporal, seed: 0, batch_size: 32}
  kitti_descriptor:
    kind: command
    command: train-descriptor
    data: pseudo_gt
    args: [--format, kitti_pseudo]
    output: latest.pt
    config: ../descriptor/kitti_pseudo.yaml
    set: [data.num_workers=8]
eval:
  caps: [cap50, cap80]
  split_file: /data/eigen_test_files.txt
  batch_size: 16
  vo: false
