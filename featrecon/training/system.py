"""The trained system: depth net + VO net + the objective, for any feature plugin.

One forward pass on a training batch (schema: :mod:`featrecon.data.schema`):

1. depth net on the reference view I_L,t+1 -> inverse depth, depth;
2. VO net on [I_L,t, I_L,t+1] -> T_ref_to_temporal (when ``loss.temporal``);
3. synthesise the reference from each live view with :func:`inverse_warp`;
4. ``L_ir`` = L1 between reference and each synthesised view (summed over views; pixels that
   project outside the live view as ``loss.out_of_view`` says);
5. ``L_fr`` = the same on dense features F of the three images, extracted once per step
   (one call on the concatenated batch) and warped with K scaled to the feature stride;
   an extractor whose reference features came with the depth
   (:meth:`~featrecon.features.FeatureExtractor.from_depth_output`) runs on the live views only;
6. ``L_ds`` = edge-aware smoothness of inverse depth;
7. ``L = l_ir L_ir + l_fr L_fr + l_ds L_ds``.

The core never names a particular feature: it only uses the
:class:`~featrecon.features.FeatureExtractor` contract.
"""
from __future__ import annotations

import contextlib

import torch
import torch.nn.functional as F
from torch import nn

from featrecon.config import Config
from featrecon.features import FeatureExtractor
from featrecon.geometry import inverse_warp, scale_intrinsics
from featrecon.losses import Objective, fill_out_of_view
from featrecon.models import DepthNet, VONet


def build_networks(cfg: Config) -> tuple[DepthNet, VONet | None]:
    """The depth net and (when the temporal loss is on) the VO net described by ``cfg.model``."""
    m = cfg.model
    depth_net = DepthNet(encoder=m.encoder, decoder=m.decoder, encoder_weights=m.encoder_weights,
                         checkpoint_encoder=m.checkpoint_encoder, activation=m.depth_activation,
                         min_depth=m.min_depth, max_depth=m.max_depth,
                         bilinear_upsample=m.bilinear_upsample, bilinear_activation=m.bilinear_activation,
                         bilinear_gain=m.bilinear_gain)
    vo_net = VONet(pose_convention=m.pose_convention, output_scale=m.vo_output_scale, init=m.vo_init) \
        if cfg.loss.temporal else None
    return depth_net, vo_net


class DepthVOSystem(nn.Module):
    """Networks + objective. ``forward(batch) -> (total_loss, terms, outputs)``.

    ``terms`` holds the unweighted loss terms (``ir_stereo``, ``ir_temporal``, ``ir``,
    ``fr``, ``ds``) as 0-d tensors; ``outputs`` holds what panels/validation need
    (``inv_depth``, ``depth``, ``T_temporal``, ``warped_stereo``, ``warped_temporal`` and
    their ``valid_*`` masks).
    """

    def __init__(self, cfg: Config, depth_net: DepthNet, vo_net: VONet | None,
                 feature: FeatureExtractor | None = None):
        super().__init__()
        self.depth_net = depth_net
        self.vo_net = vo_net
        self.feature = feature
        self.stereo = cfg.loss.stereo
        self.temporal = cfg.loss.temporal
        self.out_of_view = cfg.loss.out_of_view
        self.detach_features = cfg.feature.detach
        self.register_buffer("fill_rgb", torch.tensor(cfg.loss.fill_rgb, dtype=torch.float32), persistent=False)
        self.objective = Objective(tuple(cfg.loss.weights), cfg.loss.reduction, cfg.loss.smoothness)
        if feature is not None and not feature.trainable:
            feature.eval()
            feature.requires_grad_(False)

    def train(self, mode: bool = True):
        super().train(mode)
        if self.feature is not None and not self.feature.trainable:
            self.feature.eval()  # frozen extractors always run in eval mode
        return self

    # ------------------------------------------------------------------ pieces
    def _features(self, images: torch.Tensor) -> torch.Tensor:
        fx = self.feature
        if fx.trainable and not self.detach_features:
            return fx(images)
        with torch.no_grad():  # frozen, or trainable but detached: no graph to keep
            return fx(images)

    def _warp(self, source, depth, T, K_ref, K_src, fill=None):
        # geometry always in float32, also under autocast
        with torch.autocast(device_type=source.device.type, enabled=False):
            return inverse_warp(source.float(), depth.float(), T.float(), K_ref.float(), K_src.float(), fill=fill)

    def _image_fill(self, live: torch.Tensor):
        """What an out-of-view tap of an image samples: (1, 3, 1, 1) fill colour, or None (zeros)."""
        if self.out_of_view != "mean":
            return None
        return self.fill_rgb.to(device=live.device).view(1, 3, 1, 1)

    def _feature_fill(self, f_src: torch.Tensor):
        """Features: their per-image, per-channel mean over the live map (B, C, 1, 1), or None."""
        if self.out_of_view != "mean":
            return None
        return f_src.detach().mean((2, 3), keepdim=True)

    def forward(self, batch: dict):
        ref = batch["ref"]
        out = self.depth_net(ref)
        inv_depth, depth = out["inv_depth"], out["depth"]
        K = batch["K"]
        views = []  # (name, live image, T_ref_to_live, K_live)
        if self.stereo:
            views.append(("stereo", batch["live_stereo"], batch["T_ref_to_stereo"], batch["K_stereo"]))
        if self.temporal:
            T_t = self.vo_net(batch["live_temporal"], ref)["T"]
            out["T_temporal"] = T_t
            views.append(("temporal", batch["live_temporal"], T_t, K))

        terms: dict[str, torch.Tensor] = {}
        ir = 0.0
        for name, live, T, K_live in views:
            warped, valid = self._warp(live, depth, T, K, K_live, self._image_fill(live))
            synth, mask = fill_out_of_view(warped, valid, live.float(), self.out_of_view)
            term = self.objective.image_term(ref.float(), synth, mask)
            terms[f"ir_{name}"] = term
            ir = ir + term
            out[f"warped_{name}"], out[f"valid_{name}"] = warped, valid
        terms["ir"] = ir

        if self.feature is not None:
            lives = [live for _, live, _, _ in views]
            f_ref = self.feature.from_depth_output(out)
            if f_ref is None:
                feats = self._features(torch.cat([ref] + lives, 0)).float()
                f_ref, *f_live = feats.split(ref.shape[0], 0)
            else:  # the depth net's own features: the reference's came with its depth
                f_ref = (f_ref.detach() if self.detach_features else f_ref).float()
                f_live = list(self._features(torch.cat(lives, 0)).float().split(ref.shape[0], 0)) if lives else []
            h, w = f_ref.shape[-2:]
            sx, sy = w / ref.shape[-1], h / ref.shape[-2]
            if (h, w) == tuple(inv_depth.shape[-2:]):
                depth_f = depth
            else:  # depth at the feature map's resolution: resample inverse depth
                inv_f = F.interpolate(inv_depth.float(), size=(h, w), mode="bilinear", align_corners=False)
                depth_f = 1.0 / (inv_f + 1e-4)
            K_f = scale_intrinsics(K.float(), sx, sy)
            fr = 0.0
            for (name, _, T, K_live), f_src in zip(views, f_live):
                warped_f, valid_f = self._warp(f_src, depth_f, T, K_f, scale_intrinsics(K_live.float(), sx, sy),
                                               self._feature_fill(f_src))
                synth_f, mask_f = fill_out_of_view(warped_f, valid_f, f_src, self.out_of_view)
                term = self.objective.feature_term(f_ref, synth_f, mask_f)
                terms[f"fr_{name}"] = term
                fr = fr + term
            terms["fr"] = fr

        terms["ds"] = self.objective.smoothness_term(inv_depth.float(), ref.float())
        total = self.objective.combine(terms)
        return total, terms, out


def autocast_context(device: torch.device, amp: str):
    """Autocast for ``train.amp`` on CUDA (bf16/fp16); a no-op elsewhere."""
    if amp == "none" or device.type != "cuda":
        return contextlib.nullcontext()
    return torch.autocast(device_type="cuda", dtype=torch.bfloat16 if amp == "bf16" else torch.float16)


def load_trained(path, device="cpu"):
    """Rebuild the trained networks from a checkpoint alone -> (cfg, depth_net, vo_net or None).

    The networks are in eval mode on ``device``; ``vo_net`` is None for stereo-only runs.
    """
    from featrecon.training.checkpoint import checkpoint_config, load_checkpoint, load_state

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
    return cfg, depth_net.to(device).eval(), vo_net
