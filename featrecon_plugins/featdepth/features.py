"""The feature registration ``featdepth``: the frozen encoder of the FeatDepth auto-encoder.

images ``(B, 3, H, W)`` RGB in [0, 1] -> features ``(B, C, ceil(H/2), ceil(W/2))`` (stride 2, C = 32
by default): :meth:`featrecon_plugins.featdepth.network.FeatDepthAutoencoder.encode`.

``feature.weights`` (required) is

* a checkpoint written by ``featrecon train-featdepth`` (``kind="featdepth"``, weights in
  ``models["featdepth"]``; C is read from the weights), or
* ``untrained`` / ``untrained:SEED``: a freshly initialised net (torch seed SEED, default 0; the
  global RNG is left as it was), the untrained-feature control.
"""
from __future__ import annotations

import os

import torch

from featrecon.checkpoint import load_checkpoint, load_state
from featrecon.errors import CheckpointError, PluginError
from featrecon.features import FeatureExtractor, untrained_seed
from featrecon_plugins.featdepth.network import FeatDepthAutoencoder

NAME = "featdepth"
LAST_CONV = "encoder.6.weight"  # the feature layer of FeatDepthAutoencoder.encoder


class FeatDepthFeature(FeatureExtractor):
    """The frozen encoder: ``(B, 3, H, W) -> (B, C, ceil(H/2), ceil(W/2))``."""

    stride = 2
    trainable = False

    def __init__(self, net: FeatDepthAutoencoder) -> None:
        super().__init__()
        self.net = net
        self.channels = net.channels
        self.net.eval()
        self.net.requires_grad_(False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net.encode(images)


def load_autoencoder(weights: str) -> FeatDepthAutoencoder:
    """The auto-encoder in a ``train-featdepth`` checkpoint, sized from its weights."""
    if not weights:
        raise PluginError(f"feature {NAME!r} needs feature.weights=PATH: a checkpoint from "
                          "'featrecon train-featdepth' (or untrained[:SEED])")
    if not os.path.isfile(weights):
        raise PluginError(f"feature.weights={weights}: file not found (feature {NAME!r})")
    try:
        ckpt = load_checkpoint(weights, kind="featdepth")
    except CheckpointError as exc:
        raise PluginError(f"feature.weights={exc} (feature {NAME!r}: expected a train-featdepth checkpoint)") from None
    sd = ckpt.get("models", {}).get("featdepth")
    if not isinstance(sd, dict) or LAST_CONV not in sd:
        raise PluginError(f"feature.weights={weights}: checkpoint has no models['featdepth'] with {LAST_CONV} "
                          f"(feature {NAME!r})")
    net = FeatDepthAutoencoder(channels=int(sd[LAST_CONV].shape[0]))
    try:
        load_state(net, sd, "featdepth", weights)
    except CheckpointError as exc:
        raise PluginError(f"feature.weights={exc} (feature {NAME!r})") from None
    return net


def untrained_autoencoder(seed: int) -> FeatDepthAutoencoder:
    """A fresh 32-channel net, initialised under torch seed ``seed`` (the global RNG state is kept)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return FeatDepthAutoencoder()


def build(options: dict, context) -> FeatDepthFeature:  # noqa: ARG001 - frozen: no context needed
    """``options``: ``weights`` only (other keys are refused by :func:`featrecon.features.build_feature`,
    the feature being registered with ``options=NoOptions``)."""
    weights = str(options.get("weights") or "")
    seed = untrained_seed(weights, NAME)
    if seed is not None:
        return FeatDepthFeature(untrained_autoencoder(seed))
    return FeatDepthFeature(load_autoencoder(weights))
