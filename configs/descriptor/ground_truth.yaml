# Descriptor from GROUND-TRUTH depth and pose (the paper's "NYUv2 Feat." recipe; loss:
# featrecon_plugins/weerasekera/trainer.py). Data: posed RGB-D pairs, e.g. the synthetic renderer
#   featrecon synth --format posed_rgbd --out data/synth_posed --sequences 6 --frames 100
# or NYUv2/TUM-style sequences (--format tum). NYUv2/TUM images are 4:3: there use
#   --set descriptor.width=320 --set descriptor.height=240
# Use: featrecon train-descriptor --config configs/descriptor/ground_truth.yaml \
#        --data-root data/synth_posed --out runs/desc_gt
descriptor:
  format: posed_rgbd
  steps: 20000
  batch_size: 8
  lr: 1.0e-3
  width: 256          # the synthetic renderer's default size (KITTI aspect)
  height: 80
  hypotheses: 32      # true depth + 31 stratified inverse-depth samples along the epipolar line
  pixels: 512
  min_offset_px: 3.0
  temperature: 0.1
  levels: [0, 1, 2]   # deep supervision: full, 1/2 and 1/4 resolution
  seed: 0
train:
  log_every: 20
  ckpt_every: 1000
  val_every: 500      # held-out matching accuracy (last scene, or --val-root)
