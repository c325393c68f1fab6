"""The trained system: depth net + VO net + the objective, for any feature plugin.

One forward pass on a training batch (schema: :mod:`featrecon.data.schema`):

1. depth net on the reference view I_L,t+1 -> inverse depth, depth;
2. VO net on [I_L,t, I_L,t+1] -> T_ref_to_temporal (when ``loss.temporal``);
3. synthesise the reference from each live view with :func:`inverse_warp` (pixels that
   project outside the live view as ``loss.out_of_view`` says) -> :class:`~featrecon.objective.View`;
4. the objective: the weighted sum of the terms of ``loss.terms`` (the paper's ``ir``, ``fr``,
   ``ds`` by default, :mod:`featrecon.losses`), each given a :class:`~featrecon.objective.StepData`.

The core never names a particular feature or term: it only uses the
:class:`~featrecon.features.FeatureExtractor` and :class:`~featrecon.objective.LossTerm` contracts.
"""
from __future__ import annotations

import contextlib

import torch
from torch import nn

from featrecon.config import Config
from featrecon.features import FeatureExtractor
from featrecon.geometry import inverse_warp
from featrecon.losses import fill_out_of_view
from featrecon.models import DepthNet, VONet
from featrecon.objective import Objective, StepData, View
from featrecon.plugins import plugin_context


class DepthVOSystem(nn.Module):
    """Networks + objective. ``forward(batch) -> (total_loss, terms, outputs)``.

    ``terms`` holds every loss term unweighted and the parts the terms report (``ir``,
    ``ir_stereo``, ``ir_temporal``, ``fr``, ``ds``, ...) as 0-d tensors; ``outputs`` holds what
    panels/validation need (``inv_depth``, ``depth``, ``T_temporal``, ``warped_stereo``,
    ``warped_temporal`` and their ``valid_*`` masks). ``loss_terms``: the registry of loss
    terms (default: the installed plugins').
    """

    def __init__(self, cfg: Config, depth_net: DepthNet, vo_net: VONet | None,
                 feature: FeatureExtractor | None = None, loss_terms=None):
        super().__init__()
        self.depth_net = depth_net
        self.vo_net = vo_net
        self.feature = feature
        self.stereo = cfg.loss.stereo
        self.temporal = cfg.loss.temporal
        self.out_of_view = cfg.loss.out_of_view
        self.register_buffer("fill_rgb", torch.tensor(cfg.loss.fill_rgb, dtype=torch.float32), persistent=False)
        if loss_terms is None:  # the caller gave no registry: the installed terms
            loss_terms = plugin_context().loss_terms
        self.objective = Objective(loss_terms, cfg, feature)
        if feature is not None and not feature.trainable:
            feature.eval()
            feature.requires_grad_(False)

    def train(self, mode: bool = True):
        super().train(mode)
        if self.feature is not None and not self.feature.trainable:
            self.feature.eval()  # frozen extractors always run in eval mode
        return self

    # ------------------------------------------------------------------ pieces
    @staticmethod
    def _warp(source, depth, T, K_ref, K_src, fill=None):
        # geometry always in float32, also under autocast
        with torch.autocast(device_type=source.device.type, enabled=False):
            return inverse_warp(source.float(), depth.float(), T.float(), K_ref.float(), K_src.float(), fill=fill)

    def _image_fill(self, live: torch.Tensor):
        """What an out-of-view tap of an image samples: (1, 3, 1, 1) fill colour, or None (zeros)."""
        if self.out_of_view != "mean":
            return None
        return self.fill_rgb.to(device=live.device).view(1, 3, 1, 1)

    def forward(self, batch: dict):
        ref = batch["ref"]
        out = self.depth_net(ref)
        depth = out["depth"]
        K = batch["K"].float()
        live_views = []  # (name, live image, T_ref_to_live, K_live)
        if self.stereo:
            live_views.append(("stereo", batch["live_stereo"], batch["T_ref_to_stereo"], batch["K_stereo"]))
        if self.temporal:
            vo = self.vo_net(batch["live_temporal"], ref)
            T_t = out["T_temporal"] = vo["T"]
            if "fc1_alive" in vo:
                out["vo_fc1_alive"] = vo["fc1_alive"]
            live_views.append(("temporal", batch["live_temporal"], T_t, K))

        views = []
        for name, live, T, K_live in live_views:
            warped, valid = self._warp(live, depth, T, K, K_live, self._image_fill(live))
            live = live.float()
            synth, mask = fill_out_of_view(warped, valid, live, self.out_of_view)
            views.append(View(name, live, T.float(), K, K_live.float(), warped, valid, synth, mask))
            out[f"warped_{name}"], out[f"valid_{name}"] = warped, valid

        step = StepData(batch=batch, ref=ref.float(), outputs=out, views=views, warp=self._warp,
                        out_of_view=self.out_of_view, feature=self.feature, image_fill=self._image_fill(ref))
        total, terms = self.objective(step)
        return total, terms, out


def autocast_context(device: torch.device, amp: str):
    """Autocast for ``train.amp`` on CUDA (bf16/fp16); a no-op elsewhere."""
    if amp == "none" or device.type != "cuda":
        return contextlib.nullcontext()
    return torch.autocast(device_type="cuda", dtype=torch.bfloat16 if amp == "bf16" else torch.float16)
