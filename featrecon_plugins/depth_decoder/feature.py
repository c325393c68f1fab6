"""``depth_decoder``: the learnable depth decoder's own feature map (the paper's "Depth Feat.").

images ``(B, 3, H, W)`` RGB in [0, 1] -> ``DepthNet(images)["features"]``, ``(B, 32, H, W)``
(stride 1), computed by the depth network *under training*
(:attr:`featrecon.features.FeatureContext.depth_net`). The feature is ``trainable`` (it
changes as the depth net trains). By default (``feature.detach=true``) the training system
computes it without gradients: the feature
loss then trains the depth and the pose through the warp only. With ``feature.detach=false``
it also back-propagates into the feature map, which lets the net shrink its own features
to lower L_fr (measured: Depth Feat. collapsed to a constant depth in the synthetic ablation).

Each pixel's 32-vector is L2-normalised (``feature.normalize=true``, the default): the raw
decoder activations have no fixed scale, and the L1 feature loss on them failed both ways
in the synthetic ablation -- with gradients the net shrank its features (constant depth,
abs rel 0.456 for both seeds), without them the features grew to L_fr ~ 1e9 and the depth
net died (abs rel 3.63). Unit vectors can neither shrink nor grow.

It needs ``model.decoder=learnable`` (the bilinear decoder has no feature map); the
registration declares that as ``requires``, so the trainer switches a default config to
the learnable decoder and refuses an explicit ``model.decoder=bilinear``.

The extractor holds the depth net in a plain attribute, not as a submodule: the network
already belongs to the training system, so registering it again would list its
parameters under a second name (``feature.*``), duplicate them in the feature's
``state_dict`` (saved into checkpoints) and let ``feature.eval()`` flip the depth net's
mode. This extractor therefore has no parameters and an empty ``state_dict``.

Positional centring (``feature.center=position``, the default). After Baseline2's training
budget in the synthetic suite the decoder's features are mostly a map of *where* a pixel is,
not of what it shows: pixel position alone explained 92 % of their variance over 16 training
images (RGB: 28 %). Compared across views such a feature matches best at zero disparity, so
L_fr decreased monotonically as depth was scaled from 0.5x to 4x the prediction, and
fine-tuning with it drifted to far depth (abs rel 1.2 / 1.06 in two of three seeds against
0.40 for its Baseline2). The descriptor therefore subtracts a running per-pixel mean of
itself over the batches before (updated after every batch the depth net sees in training
mode, momentum ``feature.center_momentum``; the first batch is uncentred, and no image
cancels itself, also at batch size 1): what is left is what differs between images. With the
centring the same fine-tuning gave abs rel 0.42. ``feature.center=none`` is the plain feature.
The mean is not saved: outside training (``featrecon match`` on a checkpoint) the descriptor
is the uncentred unit vector. Outside training, ``feature.weights=CKPT`` names a ``featrecon
train`` checkpoint whose depth net computes the feature (``featrecon match --weights``).

The reference view's features are the ones the depth net computed with its depth
(:meth:`from_depth_output`), so each step runs the depth net on the reference once and
on the two live views once, not on the reference twice (a quarter less depth-net work).
In training mode BatchNorm then normalises the reference features with the statistics of
the reference batch alone, as it does for the depth, rather than those of all three views.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from featrecon.errors import FeatreconError, PluginError
from featrecon.features import FeatureExtractor, flag_option
from featrecon.models.loading import load_trained

NAME = "depth_decoder"
OPTIONS = ("weights", "normalize", "center", "center_momentum")
CENTER = ("position", "none")


class DepthDecoderFeature(FeatureExtractor):
    """Features of a :class:`~featrecon.models.DepthNet` with the learnable decoder."""

    stride = 1
    trainable = True

    def __init__(self, depth_net: nn.Module, normalize: bool = True, center: str = "position",
                 center_momentum: float = 0.5) -> None:
        super().__init__()
        if center not in CENTER:
            raise PluginError(f"feature.center={center}: expected one of {', '.join(CENTER)}")
        if not 0.0 < center_momentum <= 1.0:
            raise PluginError(f"feature.center_momentum={center_momentum}: expected a number in (0, 1]")
        object.__setattr__(self, "_depth_net", depth_net)  # not a submodule (see the module docstring)
        self.channels = int(depth_net.feature_channels)
        self.normalize = bool(normalize)
        self.center = center
        self.center_momentum = float(center_momentum)
        # (1, C, H, W) running per-pixel mean of the descriptor; not saved (empty state_dict)
        self.register_buffer("position_mean", torch.empty(0), persistent=False)

    @torch.no_grad()
    def _update_position_mean(self, f: torch.Tensor) -> None:
        batch_mean = f.detach().float().mean(0, keepdim=True)
        if self.position_mean.shape != batch_mean.shape:  # first batch, or a new resolution
            self.position_mean = batch_mean
        else:
            self.position_mean.lerp_(batch_mean, self.center_momentum)

    def _descriptor(self, features: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) decoder features -> (B, C, H, W) descriptor (normalised, centred)."""
        f = F.normalize(features, dim=1) if self.normalize else features
        if self.center == "none":
            return f
        known = self.position_mean.shape[-2:] == f.shape[-2:]
        out = f - self.position_mean.to(f.dtype) if known else f  # no mean yet: uncentred
        if self._depth_net.training:  # the mean of the batches before, so no image cancels itself
            self._update_position_mean(f)
        return out

    @property
    def depth_net(self) -> nn.Module:
        return self._depth_net

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self._descriptor(self._depth_net(images)["features"])

    def from_depth_output(self, outputs: dict) -> torch.Tensor | None:
        """The reference view's features come with its depth: no second pass over it."""
        f = outputs.get("features")
        return None if f is None else self._descriptor(f)


def _checkpoint_depth_net(path: str, device) -> nn.Module:
    """The depth net (eval mode, on ``device``) of a ``featrecon train`` checkpoint."""
    try:
        depth_net = load_trained(path, device=device).depth_net
    except FeatreconError as exc:
        raise PluginError(f"feature.weights={exc} (feature {NAME!r})") from None
    return depth_net


def build(options: dict, context) -> DepthDecoderFeature:
    """Factory: needs ``context.depth_net`` with the learnable decoder."""
    unknown = sorted(set(options) - set(OPTIONS))
    if unknown:
        raise PluginError(f"feature.{unknown[0]}: unknown option for feature {NAME!r} (options: normalize, center, center_momentum)")
    normalize = flag_option(options, "normalize", True, NAME)
    center = str(options.get("center", "position"))
    try:
        momentum = float(options.get("center_momentum", 0.5))
    except (TypeError, ValueError):
        raise PluginError(f"feature.center_momentum={options['center_momentum']}: expected a number in (0, 1]") from None
    net = getattr(context, "depth_net", None)
    weights = str(options.get("weights") or "")
    if weights and net is not None:
        raise PluginError(f"feature.weights={weights}: feature {NAME!r} takes no weights file "
                          "(it uses the depth network being trained)")
    if weights:  # outside training (e.g. featrecon match): the depth net of a featrecon train checkpoint
        net = _checkpoint_depth_net(weights, getattr(context, "device", "cpu"))
    if net is None:
        raise PluginError(f"feature {NAME!r} needs the depth network under training (context.depth_net is None) "
                          "or feature.weights=CKPT, a 'featrecon train' checkpoint whose depth net is loaded")
    if not getattr(net, "has_features", False):
        decoder = getattr(net, "decoder_name", type(net).__name__)
        raise PluginError(f"feature {NAME!r} needs model.decoder=learnable; the depth network has decoder "
                          f"{decoder!r}, which returns no feature map")
    return DepthDecoderFeature(net, normalize, center, momentum)
