# Beyond the paper on the synthetic data: the paper's objective against the later methods'
# options (loss-term plugins of featrecon_plugins/photometric/), seed by seed.
#   featrecon ablate --suite synthetic_beyond --out runs/ablation_beyond --jobs 2
# Same data, sizes and budget as synthetic_full (its Baseline / Baseline2 are trained here too);
# every row fine-tunes from its baseline of the same seed; the report's paired differences
# compare each "+" row with its paper-objective row (reference:), the others with their baseline.
# Full-FeatDepth swaps the NYUv2 descriptor for the FeatDepth auto-encoder feature, trained once
# on the suite's training images (artifact featdepth_ae) and shared by the seeds, as the descriptor is.
suite: synthetic_beyond
description: >-
  Full-NYUv2 (the paper's objective) against Full-NYUv2 + SSIM, + minimum reprojection,
  + auto-masking and + all of them; Full-FeatDepth (the FeatDepth auto-encoder feature) alone and
  + all options, against Full-NYUv2; Full-Depth against Full-Depth + all options at four scales
  (the learnable decoder). Synthetic renderer data (6 sequences x 60 frames, 2 held out),
  256x80, ResNet50-1by2 from random init, batch 4, 3 seeds by default.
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
  full_nyuv2: {weights: gt_descriptor, init_from: baseline, set: [train.steps=300]}
  # each option alone (min. reproj. and automask with the paper's L1 error), then all of them
  full_nyuv2_ssim: {reference: full_nyuv2, config: ../rows/plus/full_nyuv2_ssim.yaml, label: Full-NYUv2 + SSIM,
                    weights: gt_descriptor, init_from: baseline, set: [train.steps=300]}
  full_nyuv2_min_reprojection: {reference: full_nyuv2, config: ../rows/plus/full_nyuv2_min_reprojection.yaml,
                                label: Full-NYUv2 + min. reproj. (L1), weights: gt_descriptor, init_from: baseline,
                                set: [train.steps=300]}
  full_nyuv2_automask: {reference: full_nyuv2, config: ../rows/plus/full_nyuv2_automask.yaml,
                        label: Full-NYUv2 + automask (L1), weights: gt_descriptor, init_from: baseline,
                        set: [train.steps=300]}
  full_nyuv2_all: {reference: full_nyuv2, config: ../rows/plus/full_nyuv2_all.yaml,
                   label: Full-NYUv2 + all (SSIM + min. reproj. + automask), weights: gt_descriptor,
                   init_from: baseline, set: [train.steps=300]}
  full_featdepth: {reference: full_nyuv2, config: ../rows/plus/full_featdepth.yaml, label: Full-FeatDepth,
                   weights: featdepth_ae, init_from: baseline, set: [train.steps=300]}
  full_featdepth_all: {reference: full_nyuv2, config: ../rows/plus/full_featdepth_all.yaml, label: Full-FeatDepth + all,
                       weights: featdepth_ae, init_from: baseline, set: [train.steps=300]}
  baseline2: {}
  full_depth: {init_from: baseline2, set: [train.steps=450]}
  full_depth_all: {reference: full_depth, config: ../rows/plus/full_depth_all.yaml, label: Full-Depth + all (4 scales),
                   init_from: baseline2, set: [train.steps=450]}
artifacts:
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
  featdepth_ae:
    kind: command
    command: train-featdepth
    output: latest.pt
    set: [data.width=256, data.height=80, data.synthetic.sequences=6, data.synthetic.frames=60,
          data.synthetic.test_sequences=2, data.num_workers=0, featdepth.steps=500, featdepth.batch_size=4,
          train.log_every=10, train.ckpt_every=100]
eval:
  caps: [cap50, cap80]
  batch_size: 8
  vo: auto
  vo_lengths: [10, 20, 30, 40, 50]
  vo_step: 5
