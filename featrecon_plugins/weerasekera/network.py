"""The network: a Weerasekera-style dense descriptor (as used by the released code).

``levels`` levels (default 5) from full resolution down to 1/2^(levels-1). Level 0:
three 3x3 convs (3 -> C -> C -> C), ReLU after the first two. Level l > 0 starts with a
stride-2 3x3 conv over ``concat(image, output of level l-1)`` (3 + C channels) where the
image is resized (area) to the resolution of level l-1 (the conv's input), followed by
two 3x3 convs; ReLU after the first two convs. A top-down path then fuses from the
coarsest level: ``f'_L = f_L``, ``f'_l = f_l + up(f'_{l+1})`` with bilinear
(``align_corners=False``) upsampling to level l's exact size.

Level sizes are ``ceil(H / 2^l) x ceil(W / 2^l)`` (stride-2, padding-1 convs), so any
input size works. Images are RGB in [0, 1], normalised inside with the ImageNet mean/std.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from featrecon.features import FeatureExtractor
from featrecon.models.depth_net import ImageNormalizer

__all__ = ["WeerasekeraDescriptor"]


def _level(c_in: int, c: int, stride: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c, 3, stride=stride, padding=1),
        nn.ReLU(inplace=True),
        nn.Conv2d(c, c, 3, padding=1),
        nn.ReLU(inplace=True),
        nn.Conv2d(c, c, 3, padding=1),
    )


class WeerasekeraDescriptor(FeatureExtractor):
    """images (B, 3, H, W) in [0, 1] -> descriptors (B, channels, H, W).

    :meth:`forward_levels` returns the top-down-fused map of every level, **fine to
    coarse**: element ``l`` is ``(B, channels, ceil(H/2^l), ceil(W/2^l))`` and element 0 is
    what :meth:`forward` returns (for deep supervision at several stages).
    """

    stride = 1

    def __init__(self, channels: int = 32, levels: int = 5) -> None:
        super().__init__()
        if levels < 1:
            raise ValueError(f"levels must be >= 1, got {levels}")
        self.channels = int(channels)
        self.levels = int(levels)
        self.normalize = ImageNormalizer()
        self.blocks = nn.ModuleList(
            [_level(3, self.channels, 1)] + [_level(3 + self.channels, self.channels, 2) for _ in range(levels - 1)]
        )
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                nn.init.zeros_(m.bias)

    def forward_levels(self, images: torch.Tensor) -> list[torch.Tensor]:
        """(B, 3, H, W) -> list of ``levels`` maps, fine (full res) to coarse."""
        img = self.normalize(images)
        outs = [self.blocks[0](img)]
        for block in self.blocks[1:]:
            prev = outs[-1]
            if img.shape[-2:] != prev.shape[-2:]:
                img = F.interpolate(img, size=prev.shape[-2:], mode="area")
            outs.append(block(torch.cat([img, prev], 1)))
        fused = [outs[-1]]
        for f in reversed(outs[:-1]):
            up = F.interpolate(fused[0], size=f.shape[-2:], mode="bilinear", align_corners=False)
            fused.insert(0, f + up)
        return fused

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.forward_levels(images)[0]
