"""Depth network: ResNet encoder + FCN ("bilinear") or learnable upsampling decoder.

``DepthNet(images)`` with images ``(B, 3, H, W)`` RGB in [0, 1] returns a dict:

* ``"inv_depth"``: ``(B, 1, H, W)``, >= 0, inverse depth (1/m) at full input resolution;
* ``"depth"``: ``1 / (inv_depth + 1e-4)`` in metres (camera z), ``(B, 1, H, W)``;
* ``"features"``: ``(B, feature_channels, H, W)`` decoder features, learnable decoder only.

Images are normalised inside the network with the ImageNet mean/std
(``(x - [0.485, 0.456, 0.406]) / [0.229, 0.224, 0.225]``, torchvision's convention),
not Caffe's ``x * 255 - BGR mean``. Any ``H, W`` works: every upsampling step resizes
to the exact size of the skip blob (or of the input), so sizes need not be multiples of 32.
Bilinear upsampling uses ``align_corners=False`` (half-pixel centres, like the FCN
bilinear deconvolution).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from featrecon.models.encoders import build_encoder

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


class BilinearDecoder(nn.Module):
    """The released FCN decoder: one-channel scores, fixed bilinear x2 steps, skip scores.

    ``forward(blobs, size)`` with the 5 encoder blobs (strides 2..32) -> inverse depth
    ``(B, 1, *size)``: ``relu(0.01 * up(score))``. The top 1x1 conv (C_32 -> 1) starts at
    zero weights and bias 0.01; each skip (strides 16, 8, 4, 2) is a learnable per-channel
    scale (init 0.01, 1e-4, 1e-5, 1e-6) then a zero-initialised 1x1 conv to one channel.
    At initialisation the output is 1e-4 everywhere (positive, so the ReLU passes gradients).
    The zero-initialised convs mean the *encoder* gets no gradient on the very first step;
    it does from the second step on (as in the Caffe model).
    """

    SKIP_SCALE_INIT = (0.01, 1e-4, 1e-5, 1e-6)  # for strides 16, 8, 4, 2

    def __init__(self, channels: list[int]) -> None:
        super().__init__()
        self.top = nn.Conv2d(channels[4], 1, kernel_size=1)
        nn.init.zeros_(self.top.weight)
        nn.init.constant_(self.top.bias, 0.01)
        skip_ch = [channels[3], channels[2], channels[1], channels[0]]
        self.skip_scales = nn.ParameterList(
            [nn.Parameter(torch.full((1, c, 1, 1), s)) for c, s in zip(skip_ch, self.SKIP_SCALE_INIT)]
        )
        self.skip_convs = nn.ModuleList([nn.Conv2d(c, 1, kernel_size=1) for c in skip_ch])
        for conv in self.skip_convs:
            nn.init.zeros_(conv.weight)
            nn.init.zeros_(conv.bias)

    def forward(self, blobs: list[torch.Tensor], size) -> dict:
        score = self.top(blobs[4])
        for i, blob in enumerate(reversed(blobs[:4])):
            score = _up(score, blob.shape[-2:]) + self.skip_convs[i](blob * self.skip_scales[i])
        inv = F.relu(0.01 * _up(score, size))
        return {"inv_depth": inv}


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


class LearnableDecoder(nn.Module):
    """The paper's learnable upsampler (Baseline2; not in the released code).

    Five up-blocks (strides 16, 8, 4, 2 with encoder skips, then 1 without) with widths
    ``widths`` ending in ``feature_channels`` at full resolution; the head is a 3x3 conv
    to one channel + ReLU. ``forward(blobs, size)`` -> ``{"inv_depth": (B,1,*size),
    "features": (B, feature_channels, *size)}``. Like the bilinear decoder, the head's
    output is scaled by 0.01 before the ReLU: Adam moves every weight by about ``lr`` per
    step whatever the gradient size, and without the scaling the head's pre-activation
    crossed zero everywhere within a few steps (a dead ReLU: measured in the synthetic
    ablation). It starts with small weights (std 1e-3) and bias 10, so inverse depth starts
    at 0.1 (depth ~10 m) with the ReLU active everywhere.
    """

    def __init__(self, channels: list[int], feature_channels: int = 32, widths=(256, 128, 64, 32)) -> None:
        super().__init__()
        w = list(widths) + [feature_channels]
        skips = [channels[3], channels[2], channels[1], channels[0], 0]
        ins = [channels[4]] + w[:-1]
        self.blocks = nn.ModuleList([_UpBlock(i, s, o) for i, s, o in zip(ins, skips, w)])
        self.head = nn.Conv2d(feature_channels, 1, 3, padding=1)
        nn.init.normal_(self.head.weight, std=1e-3)
        nn.init.constant_(self.head.bias, 10.0)

    def forward(self, blobs: list[torch.Tensor], size) -> dict:
        x = blobs[4]
        targets = [b.shape[-2:] for b in reversed(blobs[:4])] + [tuple(size)]
        skips = list(reversed(blobs[:4])) + [None]
        for block, tgt, skip in zip(self.blocks, targets, skips):
            x = block(x, tgt, skip)
        return {"inv_depth": F.relu(0.01 * self.head(x)), "features": x}


class DepthNet(nn.Module):
    """Encoder + decoder; see the module docstring for inputs/outputs.

    Args:
        encoder: ``"resnet50_1by2"`` (paper), ``"resnet18"`` or ``"resnet50"``.
        decoder: ``"bilinear"`` (released FCN) or ``"learnable"`` (paper's Baseline2).
        encoder_weights: optional local state-dict file for the encoder
            (:func:`featrecon.models.encoders.build_encoder`).
        feature_channels: channels of the learnable decoder's last feature map.
        checkpoint_encoder: run encoder stages under gradient checkpointing.
    """

    def __init__(
        self,
        encoder: str = "resnet50_1by2",
        decoder: str = "bilinear",
        encoder_weights: str = "",
        feature_channels: int = 32,
        checkpoint_encoder: bool = False,
    ) -> None:
        super().__init__()
        self.normalize = ImageNormalizer()
        self.encoder = build_encoder(encoder, encoder_weights)
        self.encoder.use_checkpoint = bool(checkpoint_encoder)
        if decoder == "bilinear":
            self.decoder: nn.Module = BilinearDecoder(self.encoder.channels)
            self.feature_channels = 0
        elif decoder == "learnable":
            self.decoder = LearnableDecoder(self.encoder.channels, feature_channels)
            self.feature_channels = int(feature_channels)
        else:
            raise ValueError(f"decoder must be 'bilinear' or 'learnable', got {decoder!r}")
        self.encoder_name, self.decoder_name = encoder, decoder

    @property
    def has_features(self) -> bool:
        """True when forward returns ``"features"`` (learnable decoder)."""
        return self.feature_channels > 0

    def forward(self, images: torch.Tensor) -> dict:
        blobs = self.encoder(self.normalize(images))
        out = self.decoder(blobs, images.shape[-2:])
        out["depth"] = 1.0 / (out["inv_depth"] + INV_DEPTH_EPS)
        return out
