"""``census``: a soft census transform, as a third-party featrecon feature plugin.

images (B, 3, H, W) RGB in [0, 1] -> (B, k*k - 1, H, W), stride 1, frozen: for every
neighbour q in a k x k window around p, sigmoid((I(q) - I(p)) / temperature) on the
grey image (RGB mean). A hard census bit is (I(q) > I(p)); the sigmoid keeps it smooth,
which suits warping, and makes it invariant to brightness offsets. Borders replicate.
Options: ``--set feature.window=3|5`` (8 or 24 channels), ``feature.temperature=0.05``.
"""
import torch
import torch.nn.functional as F

from featrecon import hookimpl
from featrecon.errors import PluginError
from featrecon.features import FeatureExtractor


class SoftCensus(FeatureExtractor):
    stride, trainable = 1, False

    def __init__(self, window: int = 3, temperature: float = 0.05):
        super().__init__()
        if window not in (3, 5, 7) or temperature <= 0:
            raise PluginError(f"feature.window must be 3, 5 or 7 and feature.temperature > 0, "
                              f"got {window}, {temperature}")
        self.window, self.temperature, self.channels = window, float(temperature), window * window - 1

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        r, (h, w) = self.window // 2, images.shape[-2:]
        grey = images.mean(1, keepdim=True)
        pad = F.pad(grey, (r, r, r, r), mode="replicate")
        shifts = [pad[..., dy:dy + h, dx:dx + w] for dy in range(self.window) for dx in range(self.window)
                  if (dy, dx) != (r, r)]
        return torch.sigmoid((torch.cat(shifts, 1) - grey) / self.temperature)


@hookimpl
def featrecon_register_features(registry):
    def build(options, context):
        return SoftCensus(int(options.get("window", 3)), float(options.get("temperature", 0.05)))

    registry.add("census", build, channels=8, stride=1, trainable=False,
                 description="soft census transform, 3x3 window (feature.window=5: 24 channels)")
