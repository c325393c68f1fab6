# `make demo`: Temporal + descriptor feature loss ("Full-NYUv2" on synthetic data), CPU sized.
# The descriptor is trained first on the renderer's ground-truth depth and poses.
base: rows/full_nyuv2.yaml
data:
  width: 256
  height: 80
  num_workers: 1
  synthetic:
    frames: 150  # about 150 m per sequence: long enough for KITTI's 100 m segments
train:
  steps: 400
  batch_size: 4
  schedule: step
  lr_step: 300
  log_every: 10
  ckpt_every: 100
  panel_every: 100
  val_every: 100
  val_batches: 4
descriptor:
  steps: 200
  batch_size: 4
  width: 256
  height: 80
