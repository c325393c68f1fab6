"""The core config sections' typed defaults: every default is declared once, here, with a comment.

:class:`featrecon.config.Config` holds one of each; :mod:`featrecon.config` loads, merges,
checks and stores them (the names below are re-exported there).
"""
from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["SyntheticConfig", "DataConfig", "ModelConfig", "LossConfig", "FeatureConfig", "TrainConfig",
           "EvalConfig", "FeatureReconstructionOptions", "one_of", "positive", "non_negative"]


def one_of(default, choices: tuple):
    """A field whose value must be one of ``choices`` (checked by :func:`featrecon.config.validate`)."""
    assert default in choices, (default, choices)
    return field(default=default, metadata={"choices": tuple(choices)})


def positive(default):
    """A field whose value must be > 0."""
    return field(default=default, metadata={"check": "positive"})


def non_negative(default):
    """A field whose value must be >= 0."""
    return field(default=default, metadata={"check": "non_negative"})

@dataclass
class SyntheticConfig:
    sequences: int = positive(6)  # rendered sequences; the last `test_sequences` are held out
    frames: int = positive(60)  # frames per sequence (10 Hz)
    test_sequences: int = non_negative(2)  # held-out sequences for validation / evaluation
    seed: int = non_negative(0)  # renderer seed (deterministic output)
    clean: bool = False  # switch off every photometric nuisance (exposure, noise, vignetting)


@dataclass
class DataConfig:
    dataset: str = "synthetic"  # registered dataset: synthetic | kitti_raw | kitti_odometry | posed_rgbd | tum
    root: str = ""  # dataset root; empty for synthetic = render into cache_dir once
    width: int = positive(608)  # network input width (images are resized, K scaled)
    height: int = positive(160)  # network input height
    split: str = ""  # split file or name (kitti_raw: Eigen split file; empty = dataset default)
    # odometry sequences (empty = 00-08 / synthetic train)
    train_sequences: list[str] = field(default_factory=list)
    test_sequences: list[str] = field(default_factory=list)  # odometry sequences (empty = 09, 10 / synthetic test)
    num_workers: int = non_negative(2)  # DataLoader worker processes
    cache_dir: str = ""  # synthetic render cache (empty = $FEATRECON_CACHE or ~/.cache/featrecon)
    synthetic: SyntheticConfig = field(default_factory=SyntheticConfig)


@dataclass
class ModelConfig:
    encoder: str = one_of("resnet50_1by2", ("resnet50_1by2", "resnet18", "resnet50"))
    # bilinear (released FCN decoder) | learnable (32-ch feature decoder)
    decoder: str = one_of("bilinear", ("bilinear", "learnable"))
    encoder_weights: str = ""  # local torch state dict for the encoder (no downloads)
    # se3 (exp map, paper) | caffe ([R | R v]) | rt ([R | v])
    pose_convention: str = one_of("se3", ("se3", "caffe", "rt"))
    vo_output_scale: float = 1.0  # multiplies the VO net's raw 6-vector (1.0 = paper)
    # multiplies the translation part v of that vector once more (1.0 = paper and code). The truth
    # is ~1 m per frame against ~0.006 rad: at 1 Adam's per-weight steps, sized alike for all six
    # outputs, leave v short of the truth for hundreds of steps (docs/training.md, "VO translation").
    # Meant for the ImageNet input: with vo_input=caffe, whose steps are already ~57x larger, 10 threw
    # the temporal view out of the frame within 10 steps
    vo_translation_scale: float = positive(1.0)
    # bilinear decoder x2 steps: interpolate (paper: bilinear interpolation, border replicated) | deconv
    # (released code: Caffe's zero-padded bilinear deconvolution; darkens every level's border)
    bilinear_upsample: str = one_of("interpolate", ("interpolate", "deconv"))
    bilinear_gain: float = positive(2.0)  # bilinear decoder: fixed scale after each of the four x2 steps (code: 2)
    # bilinear decoder output, the code's ReLU in the forward pass: relu_st (gradient passed straight
    # through where it clips: a map at 0 is not dead) | relu (the code's gradient; 0 is absorbing)
    bilinear_activation: str = one_of("relu_st", ("relu_st", "relu"))
    # lr_mult of the bilinear decoder's score layer score_fr (its bias: this x the bias rule); 1 = the
    # code. Its 1x1 conv sums ~1000 non-negative channels, so each lr-sized Adam step moves the depth
    # scale: at the code's last rate a run's held-out abs rel still drifted 5-9 % (docs/training.md)
    bilinear_score_lr_mult: float = positive(1.0)
    # VO net input: imagenet (ImageNet mean/std, as the depth net) | caffe (released code: BGR in
    # 0..255 minus its mean, ~57x the magnitude; docs/training.md has the measurement)
    vo_input: str = one_of("imagenet", ("imagenet", "caffe"))
    # VO conv/FC init: caffe (xavier, uniform +-sqrt(3/fan_in), released code) | kaiming
    vo_init: str = one_of("caffe", ("caffe", "kaiming"))
    # lr_mult of the VO net's fc1 / fc2 weights (biases: 2x this, the code's bias rule). 1 = the code;
    # below 1 keeps more fc1 units alive early on (docs/results.md, "What the VO learns")
    vo_fc_lr_mult: float = positive(1.0)
    # lr_mult of the pose layer's weights (bias: 2x). 0.1 = the code; higher learns the rotation
    # sooner under supervision but moves the first self-supervised steps more (docs/results.md)
    vo_pose_lr_mult: float = positive(0.1)
    # learnable decoder output: sigmoid_st (inverse depth in [1/max_depth, 1/min_depth]; the gradient
    # back inside floored, so a saturated head recovers) | sigmoid (exact gradient: saturation is
    # absorbing) | relu (paper; an all-negative head is dead for good). The bilinear decoder is the
    # released ReLU one.
    depth_activation: str = one_of("sigmoid_st", ("sigmoid_st", "sigmoid", "relu"))
    min_depth: float = positive(0.1)  # sigmoid head: nearest depth (m)
    max_depth: float = positive(100.0)  # sigmoid head: farthest depth (m)
    checkpoint_encoder: bool = False  # gradient checkpointing of encoder stages
    # encoder BatchNorm running statistics: torch (PyTorch's momentum 0.1, ~10 batches) | caffe (the
    # released code: Caffe's average over ~1000 batches, corrected for its start, which in a run of a
    # few hundred steps still holds the first steps' statistics; docs/training.md). models/batchnorm.py
    bn_stats: str = one_of("torch", ("caffe", "torch"))
    # inverse depth at this many scales (1 = the paper's single scale; 2..4 add outputs at strides
    # 2, 4, 8 of the learnable decoder, which the loss term multiscale reads)
    scales: int = 1


@dataclass
class LossConfig:
    # the objective: loss-term name -> weight (featrecon/objective.py); the paper's L_ir, L_fr, L_ds.
    # A term registered by a plugin is added by name (loss.terms.NAME=W). Shorthand in files and
    # --set: loss.weights=[l_ir, l_fr, l_ds] sets the paper's three.
    terms: dict = field(default_factory=lambda: {"ir": 1.0, "fr": 0.1, "ds": 10.0})
    options: dict = field(default_factory=dict)  # per-term options: loss.options.NAME.KEY
    stereo: bool = True  # stereo reconstruction (I_R,t+1 -> I_L,t+1)
    temporal: bool = True  # temporal reconstruction (I_L,t -> I_L,t+1, pose from the VO net)
    # sum (released code: sum over C*H*W / batch) | mean (per pixel)
    reduction: str = one_of("sum", ("sum", "mean"))
    # paper (|dD| exp(-|dI|)) | caffe (central diff, exp(-0.33 sum|dI|))
    smoothness: str = one_of("paper", ("paper", "caffe"))
    # reference pixels that project outside the live view (see featrecon/losses.py):
    # mean (released code: the tap samples the mean colour, fill_rgb; features: their mean) |
    # zeros (black / zero features) | ignore (masked out; a pose that leaves the frame then costs 0) |
    # live (compared with the live view's pixel at the same place)
    out_of_view: str = one_of("mean", ("mean", "zeros", "ignore", "live"))
    # out_of_view=mean: RGB in [0, 1] of the fill, the released code's BGR mean (104, 117, 123) / 255
    fill_rgb: list[float] = field(default_factory=lambda: [123 / 255, 117 / 255, 104 / 255])


@dataclass
class FeatureConfig:
    name: str = ""  # registered feature plugin for the feature loss; empty = none
    weights: str = ""  # checkpoint / weights file the feature needs
    # trainable features (a feature of the depth net under training): stop the feature loss's gradients into
    # the feature map.
    # false lets the net shrink its own features to lower L_fr: measured, Depth Feat. collapsed
    # to a constant depth within 150 steps (featrecon/training/system.py)
    detach: bool = True
    options: dict = field(default_factory=dict)  # plugin-specific options


@dataclass
class TrainConfig:
    steps: int = non_negative(200000)  # total iterations
    batch_size: int = positive(8)  # samples per step (per process under DDP)
    lr: float = positive(1e-3)  # Adam learning rate
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])  # Adam betas
    eps: float = positive(1e-8)  # Adam epsilon
    # L2 weight decay, times each parameter's decay_mult (biases 0); the released code's 1e-4
    # (experiments/*/solver.prototxt; the paper names none); 0 = none
    weight_decay: float = non_negative(1e-4)
    # per-layer learning-rate multipliers the networks declare (released code: VO pose layer 0.1 / 0.2,
    # decoder skip scales 0.01) and the bias rule below; false = every parameter at train.lr
    lr_mult: bool = True
    bias_lr_mult: float = positive(2.0)  # conv/FC biases: lr x this and no weight decay (released code: 2)
    schedule: str = one_of("plateau", ("plateau", "step", "none"))
    lr_step: int = positive(80000)  # step schedule: multiply lr by lr_gamma every lr_step iterations
    # > 0: the step schedule's period is this fraction of train.steps instead
    lr_step_fraction: float = non_negative(0.0)
    # linear learning-rate warm-up over the first N iterations (schedules step / none; 0 = off, the code)
    warmup_steps: int = non_negative(0)
    lr_gamma: float = 0.1  # step/plateau decay factor
    plateau_patience: int = 3  # plateau: validation rounds without improvement before decay
    min_lr: float = 1e-6  # plateau: lower bound
    seed: int = non_negative(0)  # RNG seed (data order, init)
    device: str = "cpu"  # cpu | cuda | cuda:N
    amp: str = one_of("none", ("none", "bf16", "fp16"))  # none | bf16 | fp16 (CUDA only)
    # NHWC memory format for the nets and batches (CPU: 1.22-1.40x images/s, bench/train_step.py)
    channels_last: bool = True
    compile: bool = False  # torch.compile the networks (falls back when unsupported)
    deterministic: bool = False  # bit-identical runs on CPU for the same seed
    init_from: str = ""  # fine-tune: load model weights from this checkpoint
    log_every: int = positive(10)  # JSONL log / progress-bar update interval (steps)
    ckpt_every: int = positive(500)  # checkpoint interval (steps); a final one is always written
    panel_every: int = non_negative(500)  # PNG panel interval (steps); 0 = off
    val_every: int = non_negative(500)  # validation interval (steps); 0 = off
    # > 0: also validate every N steps from step val_tail * train.steps on, the points through which the
    # ablation's convergence rule fits its line over a run's last quarter (0 = off)
    val_tail_every: int = non_negative(0)
    val_tail: float = 0.75  # where the tail of val_tail_every starts, a fraction of train.steps in [0, 1]
    val_batches: int = positive(4)  # batches per validation round
    # stop after this many consecutive NaN/Inf steps (checked at log/ckpt/val steps)
    max_bad_steps: int = positive(10)
    grad_clip: float = non_negative(0.0)  # clip gradient norm (0 = off)
    # fused Adam kernel: faster, and it skips a non-finite step on the device (found_inf), so the
    # step has no host sync; bad steps are counted and max_bad_steps checked at log/ckpt steps
    fused_adam: bool = True
    # subnormal floats as zero on the CPU (they are 10-100x slower; featrecon/runtime.py)
    flush_denormal: bool = True


@dataclass
class EvalConfig:
    caps: list[str] = field(default_factory=lambda: ["cap50", "cap80"])  # cap50 (1-50 m), cap80 (1e-3-80 m)
    median_scaling: bool = False  # per-image median scaling (monocular models only)
    crop: str = one_of("garg", ("garg", "none"))
    grid_frames: int = non_negative(4)  # frames shown in the depth PNG grid
    # VO segment lengths (m) of the KITTI odometry metric; empty: KITTI's 100..800 m, or -- when
    # a test sequence is too short for them -- lengths that fit it (featrecon/evaluation/vo_eval.py)
    vo_lengths: list[float] = field(default_factory=list)
    vo_step: int = positive(10)  # start frames of the segments, every vo_step frames


@dataclass
class FeatureReconstructionOptions:
    """``loss.options.fr`` (the ``fr`` term's own options); the defaults are the released code's."""

    views: str = one_of("mean", ("mean", "sum"))  # each view's term weighs l_fr / 2 (mean) or l_fr (sum)
    fill: str = one_of("zeros", ("zeros", "mean"))  # what an out-of-view feature tap compares with
    combine: str = one_of("sum", ("sum", "min"))  # min: the per-pixel minimum over the views
    # MiB for a frozen feature's maps, computed once per distinct image (featrecon/feature_cache.py);
    # 0 = off (every step runs the extractor, as the released code)
    cache_mb: int = non_negative(0)
