"""Building the networks a config describes, and rebuilding trained ones from a checkpoint alone.

:func:`build_networks` is what the trainer trains; :func:`load_trained` is what evaluation,
export and the feature plugins that reuse a trained depth net load (``kind="depth_vo"``
checkpoints of ``featrecon train``, :mod:`featrecon.checkpoint`).
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import torch

from featrecon.checkpoint import checkpoint_config, load_checkpoint, load_state
from featrecon.config import Config
from featrecon.models.depth_net import DepthNet
from featrecon.models.vo_net import VONet

__all__ = ["TrainedModel", "build_networks", "load_trained"]


def build_networks(cfg: Config) -> tuple[DepthNet, VONet | None]:
    """The depth net and (when the temporal loss is on) the VO net described by ``cfg.model``."""
    m = cfg.model
    depth_net = DepthNet(encoder=m.encoder, decoder=m.decoder, encoder_weights=m.encoder_weights,
                         checkpoint_encoder=m.checkpoint_encoder, activation=m.depth_activation,
                         min_depth=m.min_depth, max_depth=m.max_depth,
                         bilinear_upsample=m.bilinear_upsample, bilinear_activation=m.bilinear_activation,
                         bilinear_gain=m.bilinear_gain, bilinear_score_lr_mult=m.bilinear_score_lr_mult,
                         scales=m.scales, bn_stats=m.bn_stats)
    vo_net = VONet(pose_convention=m.pose_convention,
                   output_scale=(m.vo_output_scale, m.vo_output_scale * m.vo_translation_scale), init=m.vo_init,
                   input_norm=m.vo_input, fc_lr_mult=m.vo_fc_lr_mult,
                   pose_lr_mult=m.vo_pose_lr_mult) \
        if cfg.loss.temporal else None
    return depth_net, vo_net


@dataclass
class TrainedModel:
    """What :func:`load_trained` returns: the stored config and the trained networks (eval mode)."""

    cfg: Config
    depth_net: DepthNet
    vo_net: VONet | None  # None for stereo-only runs
    camera: dict | None = None  # the training camera the checkpoint records (K at the network size), if any


def load_trained(path: str | os.PathLike, device: str | torch.device = "cpu") -> TrainedModel:
    """Rebuild the trained networks of a ``featrecon train`` checkpoint from the checkpoint alone.

    The networks are in eval mode on ``device``; ``vo_net`` is None for stereo-only runs.
    """
    ckpt = load_checkpoint(path, kind="depth_vo")
    cfg = checkpoint_config(ckpt, path)
    cfg.model.encoder_weights = ""  # the checkpoint holds the trained encoder
    depth_net, vo_net = build_networks(cfg)
    load_state(depth_net, ckpt["models"]["depth_net"], "depth network", path)
    if vo_net is not None:
        if "vo_net" not in ckpt["models"]:
            vo_net = None
        else:
            load_state(vo_net, ckpt["models"]["vo_net"], "VO network", path)
            vo_net = vo_net.to(device).eval()
    return TrainedModel(cfg, depth_net.to(device).eval(), vo_net, ckpt.get("camera"))
