"""Depth network: ResNet encoder + FCN ("bilinear") or learnable upsampling decoder.

``DepthNet(images)`` with images ``(B, 3, H, W)`` RGB in [0, 1] returns a dict:

* ``"inv_depth"``: ``(B, 1, H, W)``, >= 0, inverse depth (1/m) at full input resolution
  (bilinear decoder: ReLU output, may be 0; learnable decoder: see ``activation``);
* ``"depth"``: ``1 / (inv_depth + 1e-4)`` in metres (camera z), ``(B, 1, H, W)``;
* ``"features"``: ``(B, feature_channels, H, W)`` decoder features, learnable decoder only.

``DepthNet.gradient_everywhere`` says whether every output pixel passes a gradient back
(straight-through ReLU, sigmoid); otherwise (a plain ReLU) exactly the pixels with inverse depth > 0 do.

Images are normalised inside the network with the ImageNet mean/std
(``(x - [0.485, 0.456, 0.406]) / [0.229, 0.224, 0.225]``, torchvision's convention),
not Caffe's ``x * 255 - BGR mean``. Any ``H, W`` works: every upsampling step resizes
to the exact size of the skip blob (or of the input), so sizes need not be multiples of 32.
Bilinear upsampling uses ``align_corners=False`` (half-pixel centres, like the FCN
bilinear deconvolution).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from featrecon.models.batchnorm import use_running_stats
from featrecon.models.encoders import build_encoder
from featrecon.models.lr_mult import declare_lr_mult, scale_lr_mult

__all__ = ["DepthNet", "BilinearDecoder", "LearnableDecoder", "ImageNormalizer", "INV_DEPTH_EPS"]

INV_DEPTH_EPS = 1e-4  # depth = 1 / (inv_depth + INV_DEPTH_EPS)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class ImageNormalizer(nn.Module):
    """(B, 3, H, W) RGB in [0, 1] -> ImageNet-normalised; (B, 6, H, W) is two images stacked."""

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        reps = x.shape[1] // 3
        return (x - self.mean.repeat(1, reps, 1, 1)) / self.std.repeat(1, reps, 1, 1)


def _up(x: torch.Tensor, size) -> torch.Tensor:
    """Fixed bilinear resize of (B, C, h, w) to ``size`` (exact, not necessarily x2)."""
    return F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=False)


def bilinear_kernel(k: int = 4) -> torch.Tensor:
    """Caffe's ``bilinear`` filler for a ``k x k`` kernel (FCN upsampling): ``(k, k)``.

    For ``k = 4`` the 1-D taps are ``[0.25, 0.75, 0.75, 0.25]``; the 2-D kernel is their outer product.
    """
    f = (k + 1) // 2
    c = (2 * f - 1 - f % 2) / (2.0 * f)
    taps = 1 - (torch.arange(k, dtype=torch.float64) / f - c).abs()
    return torch.outer(taps, taps).float()


def caffe_upsample2x(x: torch.Tensor, size, kernel: torch.Tensor) -> torch.Tensor:
    """The released decoder's fixed ``Deconvolution`` (kernel 4, stride 2, pad 1, bilinear): (B, 1, h, w) ->
    (B, 1, 2h, 2w), cropped at the top-left corner to ``size`` (Caffe's FCN ``Crop``, offset 0).

    Caffe pads the *input* with zeros, so the outermost output rows/columns get only their
    inner taps: a constant input ``c`` gives ``0.75 c`` on the border and ``0.5625 c`` in the
    corners, ``c`` inside. Where ``2h < size`` (an input size no Caffe net could take) the
    map is resized bilinearly instead.
    """
    h, w = int(size[0]), int(size[1])
    if 2 * x.shape[-2] < h or 2 * x.shape[-1] < w:
        return _up(x, size)
    weight = kernel.to(x.dtype).to(x.device).view(1, 1, 4, 4)
    y = F.conv_transpose2d(x, weight, stride=2, padding=1)
    return y[..., :h, :w]


class BilinearDecoder(nn.Module):
    """The released FCN decoder (``score_fr`` ... ``upscore_all`` in the Caffe prototxt).

    ``forward(blobs, size)`` with the 5 encoder blobs (strides 2..32) -> inverse depth
    ``(B, 1, *size)``. Layer by layer, as in the released code:

    * ``score_fr``: 1x1 conv C_32 -> 1, zero weights (Caffe's default filler), bias 0.01;
    * four steps (strides 16, 8, 4, 2): a fixed bilinear x2 upsampling, a fixed scale ``gain``
      = 2 (``scale2x_pool5`` ... ``scale2x_pool2``), plus the skip score: a learnable
      per-channel scale of the encoder blob (``scale_pool4`` ... ``scale_pool1``, init 0.01,
      1e-4, 1e-5, 1e-6, ``lr_mult 0.01``) then a zero-initialised 1x1 conv to one channel;
    * ``upscore_all``: a last fixed x2 upsampling to the input size, then x0.01 and the ReLU.

    At initialisation the skips give 0 and the score doubles at each of the four steps:
    inverse depth ``0.01 * 2^4 * 0.01 = 0.0016`` (depth 1/0.0017 = 588 m). The zero-initialised
    convs mean the *encoder* gets no gradient on the very first step; it does from the second on.

    ``upsample`` -- how a x2 step upsamples:

    * ``"interpolate"`` (default; the paper's "bilinear upsampling"): bilinear interpolation to
      the exact skip size (half-pixel centres, border replicated). At exactly x2 these are the
      Caffe filler's 0.25 / 0.75 taps; the output starts at 0.0016 everywhere.
    * ``"deconv"`` (the released code exactly): Caffe's ``Deconvolution`` (k4, s2, p1) with the
      bilinear filler, :func:`caffe_upsample2x`. It zero-pads, so every level darkens its
      border: the initial map is 0.0016 inside but ``0.01 * (2 * 0.5625)^4 * 0.5625 * 0.01 =
      9.0e-5`` in the corners, which costs accuracy on small maps (docs/design_notes.md).

    ``activation``: the output is the released code's ReLU in the forward pass either way.
    ``"relu_st"`` (default) passes the gradient straight through where the ReLU clips, so a map
    at 0 still learns; ``"relu"`` is the code's ReLU, whose zero gradient below 0 is absorbing.
    Why it matters without ImageNet weights: with a random-init encoder, the ``score_fr`` input
    sums to about 1000 per pixel (1024 non-negative channels) and at initialisation every weight's
    gradient has the same sign, so Adam's lr-sized steps move inverse depth by about
    ``lr * 1000 * 2^4 * 0.01 = 0.16`` per step, the whole range of plausible values; with the
    plain ReLU one swing below 0 ended a run at step 3 (``tests/test_trainer.py``'s pair).

    ``score_lr_mult`` scales ``score_fr``'s learning rate (weight and bias) against the code's
    ``lr_mult`` 1 and bias rule (2, ``train.bias_lr_mult``). The same sum makes ``score_fr`` the
    one layer whose lr-sized Adam steps move the global depth scale: at the code's last rate,
    1e-5, one coherent step still moves inverse depth by ~1e-5 * 1000 * 16 * 0.01 = 1.6e-3,
    about 2 % at 10 m (docs/training.md, "Score layer rate").

    featrecon's earlier decoder is ``upsample="interpolate", gain=1`` with the plain ReLU
    (initial inverse depth 1e-4, 5000 m); checkpoints from before load with it.
    """

    SKIP_SCALE_INIT = (0.01, 1e-4, 1e-5, 1e-6)  # scale_pool4 .. scale_pool1 (strides 16, 8, 4, 2)
    SKIP_SCALE_LR_MULT = 0.01
    OUTPUT_SCALE = 0.01  # the "inv_depth" Scale layer

    ACTIVATIONS = ("relu_st", "relu")

    UPSAMPLING = ("interpolate", "deconv")

    def __init__(self, channels: list[int], upsample: str = "interpolate", activation: str = "relu_st",
                 gain: float = 2.0, score_lr_mult: float = 1.0) -> None:
        super().__init__()
        if upsample not in self.UPSAMPLING:
            raise ValueError(f"upsample must be one of {self.UPSAMPLING}, got {upsample!r}")
        if activation not in self.ACTIVATIONS:
            raise ValueError(f"activation must be one of {self.ACTIVATIONS}, got {activation!r}")
        self.upsample, self.activation, self.gain = upsample, activation, float(gain)
        self.top = nn.Conv2d(channels[4], 1, kernel_size=1)
        nn.init.zeros_(self.top.weight)
        nn.init.constant_(self.top.bias, 0.01)
        scale_lr_mult(self.top, score_lr_mult)  # the code's lr_mult 1 and bias rule, times score_lr_mult
        skip_ch = [channels[3], channels[2], channels[1], channels[0]]
        self.skip_scales = nn.ParameterList(
            [nn.Parameter(torch.full((1, c, 1, 1), s)) for c, s in zip(skip_ch, self.SKIP_SCALE_INIT)]
        )
        declare_lr_mult(self.skip_scales, all=self.SKIP_SCALE_LR_MULT)
        self.skip_convs = nn.ModuleList([nn.Conv2d(c, 1, kernel_size=1) for c in skip_ch])
        for conv in self.skip_convs:
            nn.init.zeros_(conv.weight)
            nn.init.zeros_(conv.bias)
        self.register_buffer("kernel", bilinear_kernel(4), persistent=False)

    def forward(self, blobs: list[torch.Tensor], size) -> dict:
        if self.upsample == "deconv":
            up = lambda x, s: caffe_upsample2x(x, s, self.kernel)  # noqa: E731
        else:
            up = _up
        score = self.top(blobs[4])
        for i, blob in enumerate(reversed(blobs[:4])):
            score = self.gain * up(score, blob.shape[-2:]) + self.skip_convs[i](blob * self.skip_scales[i])
        x = self.OUTPUT_SCALE * up(score, size)
        if self.activation == "relu":
            return {"inv_depth": F.relu(x)}
        return {"inv_depth": x + (F.relu(x) - x).detach()}  # relu forward, identity backward


class _UpBlock(nn.Module):
    """Upsample to the target size, conv3x3 + ELU, concat the skip (if any), conv3x3 + ELU."""

    def __init__(self, in_ch: int, skip_ch: int, out_ch: int) -> None:
        super().__init__()
        self.upconv = nn.Conv2d(in_ch, out_ch, 3, padding=1)
        self.iconv = nn.Conv2d(out_ch + skip_ch, out_ch, 3, padding=1)

    def forward(self, x: torch.Tensor, size, skip: torch.Tensor | None = None) -> torch.Tensor:
        x = F.elu(self.upconv(_up(x, size)))
        if skip is not None:
            x = torch.cat([x, skip], 1)
        return F.elu(self.iconv(x))


class _SigmoidFloor(torch.autograd.Function):
    """``sigmoid(x)`` whose gradient toward the inside never falls below ``floor``.

    Forward: ``sigmoid(x)``. Backward: ``g * max(s (1 - s), floor)`` where ``g`` pushes ``x``
    back toward 0 (a saturated output moving inward), else the exact ``g * s (1 - s)``; so a head
    pinned at a bound recovers at Adam's step size, and the floor never drives it further out.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, floor: float) -> torch.Tensor:
        s = torch.sigmoid(x)
        ctx.save_for_backward(x, s)
        ctx.floor = floor
        return s

    @staticmethod
    def backward(ctx, g: torch.Tensor):
        x, s = ctx.saved_tensors
        slope = s * (1 - s)
        inward = (x * g) > 0  # descent moves x by -g: toward 0 when x and g share a sign
        return g * torch.where(inward, slope.clamp_min(ctx.floor), slope), None


class LearnableDecoder(nn.Module):
    """The paper's learnable upsampler (Baseline2; not in the released code).

    Five up-blocks (strides 16, 8, 4, 2 with encoder skips, then 1 without) with widths
    ``widths`` ending in ``feature_channels`` at full resolution; the head is a 3x3 conv
    to one channel. ``forward(blobs, size)`` -> ``{"inv_depth": (B,1,*size),
    "features": (B, feature_channels, *size)}``; with ``scales`` > 1 also
    ``"inv_depth_scales"``: [full, stride 2, 4, 8][:scales] inverse depths, each at its own
    resolution, from 3x3 heads on the coarser up-blocks (for multi-scale loss terms).

    ``activation`` turns the head's pre-activation ``x`` into inverse depth:

    * ``"sigmoid_st"`` (default): ``1/max_depth + (1/min_depth - 1/max_depth) * sigmoid(x)``,
      bounded as later self-supervised methods do, with the gradient floored at ``SIGMOID_FLOOR``
      where it points back inside (:class:`_SigmoidFloor`). A plain sigmoid saturates as a ReLU
      dies: a head whose bias is -50 has gradient ~3e-20, far below Adam's eps, and its depth
      does not move (``tests/test_training_dynamics.py``).
    * ``"sigmoid"``: the same forward with the exact sigmoid gradient.
    * A ReLU head can die for good: once every pre-activation is negative, inverse depth is
      0 everywhere and no loss term has a gradient (it happened in the synthetic ablation:
      docs/design_notes.md).
    * ``"relu"`` (the paper's text): ``relu(0.01 * x)``; the 0.01 keeps Adam's
      lr-sized steps from moving the pre-activation across zero everywhere at once.

    The head starts with small weights (std 1e-3) and the bias that gives inverse depth
    0.1 (depth ~10 m) everywhere, for either activation.
    """

    ACTIVATIONS = ("sigmoid_st", "sigmoid", "relu")
    SIGMOID_FLOOR = 0.01  # sigmoid_st: least inward slope of the sigmoid (its largest is 0.25)
    #: parameters a fine-tuning source may lack (a model.scales=1 checkpoint has no coarse heads)
    NEW_ON_FINE_TUNE = ("coarse_heads.",)

    def __init__(self, channels: list[int], feature_channels: int = 32, widths=(256, 128, 64, 32),
                 activation: str = "sigmoid_st", min_depth: float = 0.1, max_depth: float = 100.0,
                 scales: int = 1) -> None:
        super().__init__()
        if activation not in self.ACTIVATIONS:
            raise ValueError(f"activation must be one of {self.ACTIVATIONS}, got {activation!r}")
        if not 0 < min_depth < max_depth:
            raise ValueError(f"need 0 < min_depth < max_depth, got {min_depth}, {max_depth}")
        self.activation = activation
        self.min_inv, self.max_inv = 1.0 / float(max_depth), 1.0 / float(min_depth)
        w = list(widths) + [feature_channels]
        skips = [channels[3], channels[2], channels[1], channels[0], 0]
        ins = [channels[4]] + w[:-1]
        self.blocks = nn.ModuleList([_UpBlock(i, s, o) for i, s, o in zip(ins, skips, w)])
        self.head = nn.Conv2d(feature_channels, 1, 3, padding=1)
        if not 1 <= scales <= 4:
            raise ValueError(f"scales must be 1..4, got {scales}")
        # coarser heads on the up-blocks of strides 2, 4, 8 (scales - 1 of them), as later methods
        self.coarse_heads = nn.ModuleList([nn.Conv2d(w[3 - i], 1, 3, padding=1) for i in range(scales - 1)])
        for head in [self.head, *self.coarse_heads]:
            nn.init.normal_(head.weight, std=1e-3)
            nn.init.constant_(head.bias, self.pre_activation_for(0.1))

    def pre_activation_for(self, inv_depth: float) -> float:
        """The head pre-activation that gives ``inv_depth`` (1/m)."""
        if self.activation == "relu":
            return inv_depth / 0.01
        p = (inv_depth - self.min_inv) / (self.max_inv - self.min_inv)
        p = min(max(p, 1e-6), 1 - 1e-6)
        return math.log(p / (1 - p))

    def head_to_inv_depth(self, x: torch.Tensor) -> torch.Tensor:
        if self.activation == "relu":
            return F.relu(0.01 * x)
        s = _SigmoidFloor.apply(x, self.SIGMOID_FLOOR) if self.activation == "sigmoid_st" else torch.sigmoid(x)
        return self.min_inv + (self.max_inv - self.min_inv) * s

    def forward(self, blobs: list[torch.Tensor], size) -> dict:
        x = blobs[4]
        targets = [b.shape[-2:] for b in reversed(blobs[:4])] + [tuple(size)]
        skips = list(reversed(blobs[:4])) + [None]
        stages = []
        for block, tgt, skip in zip(self.blocks, targets, skips):
            x = block(x, tgt, skip)
            stages.append(x)
        out = {"inv_depth": self.head_to_inv_depth(self.head(x)), "features": x}
        if len(self.coarse_heads):  # strides 2, 4, 8: blocks 3, 2, 1
            out["inv_depth_scales"] = [out["inv_depth"]] + [
                self.head_to_inv_depth(head(stages[3 - i])) for i, head in enumerate(self.coarse_heads)]
        return out


class DepthNet(nn.Module):
    """Encoder + decoder; see the module docstring for inputs/outputs.

    Args:
        encoder: ``"resnet50_1by2"`` (paper), ``"resnet18"`` or ``"resnet50"``.
        decoder: ``"bilinear"`` (released FCN) or ``"learnable"`` (paper's Baseline2).
        encoder_weights: optional local state-dict file for the encoder
            (:func:`featrecon.models.encoders.build_encoder`).
        feature_channels: channels of the learnable decoder's last feature map.
        checkpoint_encoder: run encoder stages under gradient checkpointing.
        activation, min_depth, max_depth: the learnable decoder's output (:class:`LearnableDecoder`).
        bilinear_upsample, bilinear_activation, bilinear_gain, bilinear_score_lr_mult: the bilinear
            decoder's upsampling, output, per-step gain and score-layer rate (:class:`BilinearDecoder`).
        scales: inverse depths at 1..4 scales (learnable decoder; ``"inv_depth_scales"``).
        bn_stats: how the encoder's BatchNorm layers average their running statistics, ``"caffe"``
            or ``"torch"`` (:mod:`featrecon.models.batchnorm`).
    """

    def __init__(
        self,
        encoder: str = "resnet50_1by2",
        decoder: str = "bilinear",
        encoder_weights: str = "",
        feature_channels: int = 32,
        checkpoint_encoder: bool = False,
        activation: str = "sigmoid_st",
        min_depth: float = 0.1,
        max_depth: float = 100.0,
        bilinear_upsample: str = "interpolate",
        bilinear_activation: str = "relu_st",
        bilinear_gain: float = 2.0,
        bilinear_score_lr_mult: float = 1.0,
        scales: int = 1,
        bn_stats: str = "torch",
    ) -> None:
        super().__init__()
        self.normalize = ImageNormalizer()
        self.encoder = build_encoder(encoder, encoder_weights)
        use_running_stats(self.encoder, bn_stats)
        self.encoder.use_checkpoint = bool(checkpoint_encoder)
        if decoder == "bilinear":
            self.decoder: nn.Module = BilinearDecoder(self.encoder.channels, bilinear_upsample, bilinear_activation,
                                                      bilinear_gain, bilinear_score_lr_mult)
            self.feature_channels = 0
        elif decoder == "learnable":
            self.decoder = LearnableDecoder(self.encoder.channels, feature_channels, activation=activation,
                                            min_depth=min_depth, max_depth=max_depth, scales=scales)
            self.feature_channels = int(feature_channels)
        else:
            raise ValueError(f"decoder must be 'bilinear' or 'learnable', got {decoder!r}")
        if bilinear_score_lr_mult != 1.0 and decoder != "bilinear":
            raise ValueError(f"bilinear_score_lr_mult={bilinear_score_lr_mult} applies to the bilinear decoder only "
                             f"(its score_fr layer), not to decoder {decoder!r}")
        if scales > 1 and decoder != "learnable":
            raise ValueError("scales > 1 needs the learnable decoder (its up-blocks give the coarser outputs)")
        self.encoder_name, self.decoder_name = encoder, decoder

    @property
    def new_on_fine_tune(self) -> tuple[str, ...]:
        """State-dict key prefixes that a checkpoint this net fine-tunes from may lack (new layers)."""
        return tuple(f"decoder.{p}" for p in getattr(self.decoder, "NEW_ON_FINE_TUNE", ()))

    @property
    def gradient_everywhere(self) -> bool:
        """True when every output pixel passes a gradient, also where inverse depth is 0."""
        return getattr(self.decoder, "activation", "relu") in ("relu_st", "sigmoid", "sigmoid_st")

    @property
    def has_features(self) -> bool:
        """True when forward returns ``"features"`` (learnable decoder)."""
        return self.feature_channels > 0

    def forward(self, images: torch.Tensor) -> dict:
        blobs = self.encoder(self.normalize(images))
        out = self.decoder(blobs, images.shape[-2:])
        out["depth"] = 1.0 / (out["inv_depth"] + INV_DEPTH_EPS)
        return out
