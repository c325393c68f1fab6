# `make demo`: Temporal + descriptor feature loss ("Full-NYUv2" on synthetic data), CPU sized.
# The descriptor is trained first on the renderer's ground-truth depth and poses.
base: rows/full_nyuv2.yaml
# Commands featrecon/demo.py runs before the main job, each through the command registry as
# `featrecon COMMAND --config configs/demo.yaml --out OUT/<out> [--data-root DATA] [--set ...]`
# (skipped when OUT/<out>/summary.json exists, resumed when OUT/<out>/<output> does):
#   data: render the training sequences in this layout first (--data-root; the main job's KITTI-layout
#     render comes first and the other layout links its files)
#   steps: the config key FEATRECON_DEMO_STEPS sets too; into: the main job's key set to OUT/<out>/<output>
#   title / data_title: the stage lines ({cfg.KEY} = a value of this config, {n} = training sequences)
prerequisites:
  - command: train-descriptor
    title: "descriptor training ({cfg.descriptor.steps} steps)"
    data: posed_rgbd
    data_title: "synthetic data ({cfg.data.synthetic.sequences} sequences; the {n} training ones also as posed RGB-D for the descriptor)"
    out: descriptor
    set: [data.dataset=posed_rgbd]
    steps: descriptor.steps
    output: latest.pt
    into: feature.weights
# Steps: 1500 of the main job. At 500 (configs/demo_quick.yaml) the depth shows its structure but
# the VO follows little of sequence 04's turn; at 1500 it follows the turn (four runs, 2026-12-24,
# docs/results.md, make demo). The whole demo takes 7-9 min on a 2-core CPU that runs a step in
# 0.26 s, and about 23 min on one that needs 0.73 s (both measured 2026-12-24).
# The learnable decoder (its 32-channel map and skip connections at every scale): at 500
# iterations the released bilinear decoder, whose fine skip scales start at 0.01 ... 1e-6 with
# lr multiplier 0.01, still gives a smooth gradient, the learnable one shows the boxes and the road's
# edge (docs/results.md, make demo). Schedule: the released code's step decay (x0.1 at 40 % and 80 %,
# its 80k of 200k). Validation and panels every 250 steps.
# VO input: the released code's (BGR in 0..255 minus its mean). Measured on the demo's data
# (2026-12-23): with the ImageNet-normalised input (one run) the VO predicted an almost constant
# yaw on the held-out sequences (spread 0.008-0.016 degrees against the truth's 0.34-0.49; slope
# of estimate on truth 0.00-0.02); with the code's input (two runs) it follows part of the turns
# (spread 0.21-0.28 degrees, slope 0.21-0.37). docs/results.md, make demo.
model:
  decoder: learnable
  vo_input: caffe
data:
  width: 256
  height: 80
  num_workers: 1
  synthetic:
    frames: 150  # about 150 m per sequence: long enough for KITTI's 100 m segments
# The frozen descriptor's maps, computed once per distinct frame instead of every step (the frames
# repeat: no augmentation; featrecon/feature_cache.py): 2.5 MiB per 256x80 map, so the 1200
# training images (left and right) and the validation frames take about 3.1 GB of memory.
# bench/feature_cache.py measures the extractor's time on this pattern.
loss:
  options:
    fr:
      cache_mb: 3400
train:
  # No weight decay (the released code's 1e-4 is featrecon's default): measured on the demo's main job
  # (2026-12-24, 1 thread, seeds 0-2, and seed 0 of make demo at 2 threads), 1e-4 gave abs rel +0.002 ...
  # +0.007 on all four pairs and a VO within the seed spread (docs/results.md, make demo); 0 is also what
  # the converged suite runs at.
  weight_decay: 0
  steps: 1500
  batch_size: 4
  schedule: step
  lr_step_fraction: 0.4
  log_every: 10
  ckpt_every: 100
  panel_every: 250
  val_every: 250
  val_batches: 4
descriptor:
  steps: 200
  batch_size: 4
  width: 256
  height: 80
