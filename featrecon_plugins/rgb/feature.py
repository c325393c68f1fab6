"""``rgb``: the identity feature (3 channels, stride 1): the photometric loss itself."""
import torch

from featrecon.features import FeatureExtractor


class RGBFeature(FeatureExtractor):
    channels = 3
    stride = 1
    trainable = False

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return images
