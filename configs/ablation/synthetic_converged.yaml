# Budget-matched synthetic ablation whose runs settle (CPU, 2 cores, --jobs 2):
#   featrecon ablate --suite synthetic_converged --out runs/ablation_converged --jobs 2
# Choices, each from a measurement (2026-12-20; 1 torch thread per job, batch 4):
# * 256x80 images, ResNet50-1by2 (the paper's encoder) from random init. 160x48 is 2x cheaper
#   (0.19 / 0.47 s per Temporal step, bilinear / learnable decoder, against 0.37 / 1.00 s), but
#   there the bilinear decoder's coarsest map is 5x2 cells and Baseline settled at abs rel 1.45 /
#   1.56 (seeds 0 / 1, 750 iterations; 256x80: 0.53 at 400). ResNet18 is not faster (0.27 / 0.48 s
#   at 160x48). The other suites keep their sizes.
# * Data: 8 rendered sequences x 60 frames, 2 held out (360 training frames, 1.5x synthetic_full).
# * Budget: every compared row totals `budget` iterations from random init. The released code
#   chains its models (Temporal from the stereo model, experiments/depth_odometry/train.sh; Full
#   from Temporal, experiments/depth_odometry_feature/train.sh), so the chained rows spend the
#   budget in three stages of budget/3: Baseline-Baseline-Baseline ("Baseline, continued", the
#   control of "more training"), Baseline-Temporal-Temporal (Temporal), Baseline-Baseline-Feature
#   (NYUv2 / KITTI Feat.), Baseline-Temporal-Full (Full-NYUv2); the learnable rows likewise.
#   Baseline itself trains the whole budget in one run.
# * Budget 900 (stages of 300), schedule steps at 0.25 and 0.5 of each run's own iterations
#   (train.lr_step_fraction=0.25; the released code's step decay x0.1, its steps at 80k of 200k, 0.4),
#   so every run ends at 1e-5 after 1e-3 and 1e-4, and the final rate spans its last half: the last
#   quarter, the window of the convergence rule, starts 0.25 N after the step to 1e-5. Why: at the
#   600 of the reports before (stages of 200, steps at 0.3 and 0.6), 3 of 69 runs had not converged,
#   every one a VO of the learnable rows whose t_err still fell for up to 60 iterations after the
#   step to 1e-5, inside the window, and then stayed flat (Full-Depth seed 0: 26.0, 25.6, 24.8, 24.3,
#   24.3, 24.3 % every 10). At 600 a window that late would have left 40 iterations at 1e-3 per
#   stage (period 0.2); a shorter high-rate phase settled at a worse VO (period 0.25 at 600,
#   2026-12-23, docs/results.md). Here each stage has 75 iterations at 1e-3 and 75 at 1e-4 (at 600:
#   60 and 60), then 75 at 1e-5 before the window. Cost: 1.5 times the training of 600 per run; 1200
#   (stages of 400) was started first and stopped: 900 took 92.8 min, so 1200 would take about two
#   hours.
#   Earlier choices of the period at 600: 0.375 (1e-5 over exactly the last quarter; 60 of 69 runs
#   converged), 0.3 (66 of 69), 0.4 (the window's first point in the 1e-4 phase, where t_err jumps
#   by up to 7 points in 10 iterations); their reports are kept beside this file's.
# * VO translation x10 on every row with a VO net (model.vo_translation_scale=10, featrecon's own;
#   the default 1 is the paper's and the code's raw pose vector). Measured (2026-12-24, stage 2 from
#   this suite's stage-1 models, seed 0): at 1 the VO's translation was 0.02 / 0.09 m at step 40
#   against the truth's 0.87 (Temporal / Temporal2), at 10 0.79 / 0.69 m; t_err at the end 37.1 ->
#   24.3 % and 25.3 -> 20.3 %, abs rel 0.840 -> 0.570 and 0.400 -> 0.368 (docs/training.md,
#   "VO translation"). Cost: none (one multiplication).
# * The bilinear decoder's score layer (score_fr, the 1x1 conv over the encoder's 1024 channels) at
#   lr_mult 0.01 on every bilinear row (model.bilinear_score_lr_mult=0.01, featrecon's own; the
#   default 1 is the code's; 0.01 is the code's own multiplier of the decoder's skip Scale layers).
#   That conv sums ~1000 non-negative inputs, so each lr-sized Adam step moves the depth scale: at
#   1 the held-out abs rel of 3 of 5 Baseline stage-1 runs still drifted 5-9 % at the final rate 1e-5,
#   and swapping score_fr's weights alone back to those of 20 steps before undid the drift (seed 2:
#   0.773 -> 0.711; every other part swapped: 0.773-0.775). Measured (2026-12-24, Baseline stage 1,
#   seeds 0-4, validation frames): lr_mult 1 / 0.1 / 0.01 / 0.001: 2 / 5 / 5 / 5 of 5 converged, abs rel
#   0.743-0.785 / 0.768-0.805 / 0.604-0.704 / 0.565-0.630; seed 0 through stage 2 and NYUv2 Feat.:
#   0.735 / - / 0.564 / 0.603 and 0.246 / - / 0.184 / 0.201 (docs/training.md, "Score layer rate").
#   Cost: none.
# * Validation every 50 iterations on the held-out sequences (abs rel; VO t_err on the whole
#   sequences for rows with a VO net), and every 20 over each run's last quarter (train.val_tail_every):
#   the report's learning curves and the points its convergence rule fits a line through (5 per
#   300-iteration stage, 14 for a 900-iteration run). Cost: the tail adds 3 rounds to each stage and
#   9 to each 900-iteration run (a round: 5-8 s at 1 thread on a CPU that runs a Baseline step in
#   0.24 s).
# * No weight decay (train.weight_decay=0): the value the reports of this file were run at, before the
#   default became the released code's 1e-4. Measured (2026-12-24, Baseline and the Temporal chain,
#   seeds 0-2, 1e-4 against 0): Baseline abs rel 0.602 / 0.613 / 0.596 against 0.622 / 0.614 / 0.595;
#   Temporal 0.513 / 0.512 / 0.480 against 0.505 / 0.485 / 0.501, t_err 20.1 / 17.8 / 21.0 against
#   21.2 / 13.2 / 21.7 %; not converged (Temporal and its stage 2) 3 of 6 against 4 of 6: within the
#   seed spread, so the file keeps 0 and its reports stay what it reproduces (docs/results.md).
# Wall time of seeds 0-2 (2026-12-24, 4b979a2): 92.8 min, over the 90-minute goal; per step (1 thread,
# 2 jobs) Baseline 0.17 s ... Full-Depth 1.31 s, the learnable rows 145 of 174 run-minutes
# (docs/results.md). 49 of the 51 runs converged, every VO curve included.
# ImageNet Feat. runs only with local weights: --set artifacts.imagenet.path=W.pt
suite: synthetic_converged
description: >-
  Every row of the paper's ablation at one training budget (iterations from random init,
  starting models included) on the synthetic renderer's data (8 sequences x 60 frames, 2 held
  out), 256x80, ResNet50-1by2 from random init, batch 4, the released code's step schedule,
  out-of-view taps as the code (mean colour; features 0). Fine-tuned rows chain as the released
  code's train.sh files do, each against a control of the same stages.
dataset: synthetic, 256x80
device: cpu
seeds: [0, 1, 2]
budget: 900
set:
  - data.width=256
  - data.height=80
  - data.synthetic.sequences=8
  - data.synthetic.frames=60
  - data.synthetic.test_sequences=2
  - data.num_workers=0
  - model.encoder=resnet50_1by2
  - train.batch_size=4
  - train.schedule=step
  - train.lr_step_fraction=0.25
  - train.weight_decay=0
  - train.log_every=10
  - train.ckpt_every=100
  - train.val_every=50
  - train.val_tail_every=20
  - train.val_batches=8
  - train.panel_every=0
rows:
  baseline: {set: [model.bilinear_score_lr_mult=0.01]}
  baseline_s1: {config: ../rows/baseline.yaml, label: "Baseline (stage 1)", start: true,
                set: [train.steps=300, model.bilinear_score_lr_mult=0.01]}
  baseline_s2: {config: ../rows/baseline.yaml, label: "Baseline (stage 2)", start: true, init_from: baseline_s1,
                set: [train.steps=300, model.bilinear_score_lr_mult=0.01]}
  baseline_continued: {config: ../rows/baseline.yaml, label: "Baseline, continued", init_from: baseline_s2,
                        set: [model.bilinear_score_lr_mult=0.01]}
  temporal_s2: {config: ../rows/temporal.yaml, label: "Temporal (stage 2)", start: true, init_from: baseline_s1,
                set: [train.steps=300, model.vo_translation_scale=10, model.bilinear_score_lr_mult=0.01]}
  temporal: {init_from: temporal_s2, reference: baseline_continued,
             set: [model.vo_translation_scale=10, model.bilinear_score_lr_mult=0.01]}
  imagenet_feat: {weights: imagenet, init_from: baseline_s2, reference: baseline_continued,
                 set: [model.bilinear_score_lr_mult=0.01]}
  kitti_feat: {weights: kitti_descriptor, init_from: baseline_s2, reference: baseline_continued,
              set: [model.bilinear_score_lr_mult=0.01]}
  nyuv2_feat: {weights: gt_descriptor, init_from: baseline_s2, reference: baseline_continued,
              set: [model.bilinear_score_lr_mult=0.01]}
  full_nyuv2: {weights: gt_descriptor, init_from: temporal_s2, reference: temporal,
               set: [model.vo_translation_scale=10, model.bilinear_score_lr_mult=0.01]}
  baseline2: {}
  baseline2_s1: {config: ../rows/baseline2.yaml, label: "Baseline2 (stage 1)", start: true, set: [train.steps=300]}
  baseline2_s2: {config: ../rows/baseline2.yaml, label: "Baseline2 (stage 2)", start: true, init_from: baseline2_s1,
                 set: [train.steps=300]}
  baseline2_continued: {config: ../rows/baseline2.yaml, label: "Baseline2, continued", init_from: baseline2_s2,
                        reference: baseline2}
  temporal2_s2: {config: ../rows/temporal2.yaml, label: "Temporal2 (stage 2)", start: true, init_from: baseline2_s1,
                 set: [train.steps=300, model.vo_translation_scale=10]}
  temporal2: {init_from: temporal2_s2, reference: baseline2_continued, set: [model.vo_translation_scale=10]}
  depth_feat: {init_from: baseline2_s2, reference: baseline2_continued}
  full_depth: {init_from: temporal2_s2, reference: temporal2, set: [model.vo_translation_scale=10]}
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
    set: [descriptor.steps=200, descriptor.batch_size=4, descriptor.width=256, descriptor.height=80,
          train.val_every=100, train.ckpt_every=50, data.num_workers=0]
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
