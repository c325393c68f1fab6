"""The FeatDepth-style auto-encoder: a small encoder whose output is the dense feature, and a decoder
that reconstructs the image from it (Shu et al., ECCV 2020, "Feature-metric Loss for
Self-supervised Learning of Depth and Egomotion", in a size that trains on a CPU).

images ``(B, 3, H, W)`` RGB in [0, 1]
-> :meth:`FeatDepthAutoencoder.encode`: features ``(B, C, ceil(H/2), ceil(W/2))`` (stride 2;
   feature pixel ``j`` is centred on input pixel ``2j``, the 3x3 / stride 2 / padding 1 rule,
   which is how the trainer scales K for a stride-2 map)
-> :meth:`FeatDepthAutoencoder.decode`: reconstruction ``(B, 3, H, W)`` in [0, 1].

Encoder: conv3x3 3->16, conv3x3/2 16->32, conv3x3 32->32 (dilation 2), conv3x3 32->C, ELU between
(the feature itself is linear). A receptive field of 17 input pixels, so that a pixel of a
weakly textured surface still sees texture. Decoder: conv3x3 C->32, bilinear x2 to the input
size, conv3x3 32->16, conv3x3 16->3, sigmoid. Images are normalised with the ImageNet
mean/std first, as the depth network does.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from featrecon.models.depth_net import ImageNormalizer


def _conv(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation)


class FeatDepthAutoencoder(nn.Module):
    """``encode(images) -> (B, C, ceil(H/2), ceil(W/2))``; ``decode(features, size) -> (B, 3, *size)``."""

    def __init__(self, channels: int = 32) -> None:
        super().__init__()
        self.channels = int(channels)
        self.normalize = ImageNormalizer()
        self.encoder = nn.Sequential(_conv(3, 16), nn.ELU(), _conv(16, 32, stride=2), nn.ELU(),
                                     _conv(32, 32, dilation=2), nn.ELU(), _conv(32, self.channels))
        self.decoder_in = nn.Sequential(_conv(self.channels, 32), nn.ELU())
        self.decoder_out = nn.Sequential(_conv(32, 16), nn.ELU(), _conv(16, 3), nn.Sigmoid())

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        return self.encoder(self.normalize(images))

    def decode(self, features: torch.Tensor, size) -> torch.Tensor:
        x = self.decoder_in(features)
        x = F.interpolate(x, size=(int(size[0]), int(size[1])), mode="bilinear", align_corners=False)
        return self.decoder_out(x)

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """images -> (features, reconstruction)."""
        f = self.encode(images)
        return f, self.decode(f, images.shape[-2:])
