"""Losses of Depth-VO-Feat: masked L1 reconstruction, edge-aware smoothness, and the paper's
three loss terms ``ir``, ``fr``, ``ds`` (weighted by ``loss.terms``, default 1, 0.1, 10).

Reductions (``reduction=``):

* ``"sum"`` -- the released Caffe code's normalisation and the paper's "sum over
  pixels": sum over C*H*W of every image, divided by the batch size only. The
  weights ``ir: 1, fr: 0.1, ds: 10`` were tuned for these sums.
* ``"mean"`` -- a per-element mean (over valid pixels and channels). Converting
  weights: a sum term equals ``C * N_valid`` times its mean term, so the mean
  reduction matches the sum objective (up to the overall factor H*W) with weights
  ``[l_ir * 3, l_fr * C_feat, l_ds * 1]`` (masks aside), e.g. ``[3, 3.2, 10]`` for a
  32-channel feature; the smoothness term has one channel.

Out-of-view pixels (``loss.out_of_view``, applied by :func:`fill_out_of_view`): a reference
pixel that projects outside the live view has nothing to be compared with.

* ``"mean"`` (default; the released code): the tap samples the mean colour
  (``loss.fill_rgb``, Caffe's BGR mean 104, 117, 123), because Caffe warps mean-subtracted
  images with zero padding; features sample 0, as the code's features are not
  mean-subtracted (``loss.options.fr.fill``; ``mean``: each live map's per-channel mean).
  Every pixel counts; an out-of-view pixel costs its distance from
  the mean colour, which is still more than a far depth whose tap lands inside the view
  costs, so the stereo pair's left margin is still pulled far (docs/design_notes.md).
  :class:`~featrecon.training.system.DepthVOSystem` passes the fill to :func:`inverse_warp`.
* ``"zeros"``: it is compared with the zeros the bilinear sampler returns there (black in
  [0, 1] RGB). The error pulls depth at the image margins (stereo: the left margin)
  towards values that keep the tap inside the view.
* ``"ignore"``: it is masked out. This has a degenerate optimum: a pose that moves the whole
  live view out of frame leaves no valid pixel and a loss of 0, below the true pose's
  (``tests/test_losses.py`` shows it on rendered frames; a training run that found it:
  docs/design_notes.md).
* ``"live"``: it is compared with the live view's own pixel at the same place (the error of
  not warping at all). That costs as much as no motion, so leaving the frame gains nothing,
  and it gives no gradient, so it pulls on nothing.
"""
from __future__ import annotations

import dataclasses

import torch
import torch.nn.functional as F

from featrecon.config import field_constraints, typed_options
from featrecon.defaults import FeatureReconstructionOptions
from featrecon.errors import ConfigError
from featrecon.feature_cache import FeatureCache
from featrecon.geometry import scale_intrinsics
from featrecon.objective import LossTerm, StepData, TermContext

_FR_CHOICES = field_constraints(FeatureReconstructionOptions)[0]  # loss.options.fr: one place for its choices

__all__ = ["reconstruction_l1", "edge_aware_smoothness", "fill_out_of_view", "REDUCTIONS", "OUT_OF_VIEW",
           "ImageReconstruction", "FeatureReconstruction", "DepthSmoothness"]

REDUCTIONS = ("sum", "mean")
OUT_OF_VIEW = ("mean", "zeros", "ignore", "live")


def fill_out_of_view(warped: torch.Tensor, valid: torch.Tensor, live: torch.Tensor, mode: str):
    """Apply ``loss.out_of_view`` -> ``(synthesised, mask or None)`` for :func:`reconstruction_l1`.

    warped, live: (B, C, H, W) -- the synthesised view and the unwarped live view (images or
    features); valid: (B, 1, H, W) bool, True where the tap lies inside the live view.
    """
    if mode in ("zeros", "mean"):
        return warped, None  # the sampler already returned zeros / the fill outside
    if mode == "ignore":
        return warped, valid
    if mode == "live":
        return torch.where(valid, warped, live.to(warped.dtype)), None
    raise ValueError(f"out_of_view must be one of {OUT_OF_VIEW}, got {mode!r}")


def _reduce(err: torch.Tensor, mask: torch.Tensor | None, reduction: str) -> torch.Tensor:
    """err (B,C,H,W), mask (B,1,H,W) or None -> scalar."""
    B, C = err.shape[:2]
    if mask is not None:
        m = mask.to(err.dtype)
        err = err * m
    if reduction == "sum":
        return err.sum() / B
    if reduction == "mean":
        if mask is None:
            return err.mean()
        return err.sum() / (C * m.sum()).clamp_min(1.0)
    raise ValueError(f"reduction must be one of {REDUCTIONS}, got {reduction!r}")


def reconstruction_l1(target: torch.Tensor, synthesised: torch.Tensor, valid: torch.Tensor | None = None,
                      reduction: str = "sum") -> torch.Tensor:
    """L1 between a target and a synthesised view (images or features, any C).

    target, synthesised: (B, C, H, W); valid: (B, 1, H, W) bool/float or None.
    """
    return _reduce((target - synthesised).abs(), valid, reduction)


def edge_aware_smoothness(inv_depth: torch.Tensor, image: torch.Tensor, variant: str = "paper",
                          reduction: str = "sum") -> torch.Tensor:
    """Edge-aware smoothness of inverse depth: (B,1,H,W), image (B,3,H,W) -> scalar.

    * ``"paper"``: forward differences, ``|d_x D| exp(-mean_c |d_x I_c|) + (same in y)``.
      With ``reduction="mean"`` this is exactly kornia's ``inverse_depth_smoothness_loss``.
    * ``"caffe"`` (released code): central differences ``[-0.5, 0, 0.5]`` on the valid
      interior only, weight ``exp(-0.33 * sum_c |d I_c|)``.

    ``"sum"`` sums each direction's map over pixels (per image, averaged over the
    batch); ``"mean"`` averages each direction's map; x and y terms are added.
    """
    if variant == "paper":
        ddx = (inv_depth[..., :, 1:] - inv_depth[..., :, :-1]).abs()
        ddy = (inv_depth[..., 1:, :] - inv_depth[..., :-1, :]).abs()
        wx = torch.exp(-(image[..., :, 1:] - image[..., :, :-1]).abs().mean(1, keepdim=True))
        wy = torch.exp(-(image[..., 1:, :] - image[..., :-1, :]).abs().mean(1, keepdim=True))
    elif variant == "caffe":
        ddx = 0.5 * (inv_depth[..., :, 2:] - inv_depth[..., :, :-2]).abs()
        ddy = 0.5 * (inv_depth[..., 2:, :] - inv_depth[..., :-2, :]).abs()
        wx = torch.exp(-0.33 * (0.5 * (image[..., :, 2:] - image[..., :, :-2])).abs().sum(1, keepdim=True))
        wy = torch.exp(-0.33 * (0.5 * (image[..., 2:, :] - image[..., :-2, :])).abs().sum(1, keepdim=True))
    else:
        raise ValueError(f"smoothness variant must be 'paper' or 'caffe', got {variant!r}")
    return _reduce(ddx * wx, None, reduction) + _reduce(ddy * wy, None, reduction)


# ------------------------------------------------------------- the paper's terms
# Registered through featrecon_register_loss_terms like any other term (featrecon.loss_terms).

class ImageReconstruction(LossTerm):
    """``ir``: L1 between the reference and every synthesised view, summed over the views.

    -> ``{"ir": sum, "ir_<view>": each}``; ``loss.reduction`` as :func:`reconstruction_l1`.
    """

    def __init__(self, reduction: str = "sum") -> None:
        super().__init__()
        self.reduction = reduction

    def forward(self, step: StepData) -> dict:
        parts = {f"ir_{v.name}": reconstruction_l1(step.ref, v.synth, v.mask, self.reduction) for v in step.views}
        parts["ir"] = sum(parts.values(), step.ref.new_zeros(()))
        return parts


class FeatureReconstruction(LossTerm):
    """``fr``: the same L1 on dense features of the reference and the warped live views.

    The features of the three images come from one call of the extractor on the
    concatenated batch, and are warped with K scaled to the feature stride (depth resampled
    when the map is coarser). An extractor whose reference features came with the depth
    (:meth:`~featrecon.features.FeatureExtractor.from_depth_output`) runs on the live views
    only. ``feature.detach`` (trainable extractors): computed without a graph, so the term
    trains depth and pose through the warp only. Out-of-view taps of a feature map follow
    ``loss.out_of_view``; under ``mean`` (the images' mean colour) a feature tap is filled as
    ``fill`` says: ``"zeros"`` (the released code: its features are not mean-subtracted, so the
    sampler's zero padding is a zero feature) or ``"mean"`` (each live map's per-channel mean).
    ``views`` combines the per-view terms: ``"mean"`` (the released code,
    ``experiments/depth_odometry_feature/train.prototxt``: one ``AbsLoss`` over the views
    concatenated into one batch, so with two views each weighs half of ``loss.terms.fr``) or
    ``"sum"`` (each view the full weight, as each image view of ``ir``).
    -> ``{"fr": combined, "fr_<view>": each}``.

    ``combine="min"`` (``loss.options.fr.combine=min``, later methods' minimum reprojection on
    the features): per pixel the smaller channel-summed error of the views instead of their
    sum (a pixel occluded in one live view is explained by the other) -> ``{"fr": value}``.
    (An SSIM error is not offered for features: its constants assume values in [0, 1].)

    ``cache_mb`` > 0 (``loss.options.fr.cache_mb``): a frozen feature's maps are computed once per
    distinct image and kept in that many MiB (:class:`~featrecon.feature_cache.FeatureCache`);
    the same values as computing them every step, up to the batch's float rounding.
    """

    COMBINES = _FR_CHOICES["combine"]
    VIEWS = _FR_CHOICES["views"]
    FILLS = _FR_CHOICES["fill"]

    def __init__(self, feature, detach: bool, reduction: str = "sum", combine: str = "sum",
                 views: str = "mean", fill: str = "zeros", cache_mb: int = 0) -> None:
        super().__init__()
        object.__setattr__(self, "_feature", feature)  # the system owns it: not a submodule here
        for name, value, allowed in (("combine", combine, self.COMBINES), ("views", views, self.VIEWS),
                                     ("fill", fill, self.FILLS)):
            if value not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
        self.detach = bool(detach)
        self.reduction = reduction
        self.combine, self.views, self.fill = combine, views, fill
        self.cache = None
        if cache_mb > 0:
            if feature is None or feature.trainable:
                raise ConfigError("loss.options.fr.cache_mb: needs a frozen feature; this run's feature "
                                  "trains with the depth net, so its maps change every step (set 0)")
            self.cache = FeatureCache(cache_mb * 2 ** 20)

    def _features(self, images: torch.Tensor) -> torch.Tensor:
        fx = self._feature
        if fx.trainable and not self.detach:
            return fx(images)
        if self.cache is not None:
            return self.cache(fx, images)
        with torch.no_grad():  # frozen, or trainable but detached: no graph to keep
            return fx(images)

    def _fill(self, f_src: torch.Tensor, out_of_view: str):
        """The out-of-view value of a live feature map (B, C, 1, 1) under ``out_of_view=mean``
        (zeros, or its per-image, per-channel mean), else None."""
        if out_of_view != "mean":
            return None
        if self.fill == "zeros":
            return f_src.new_zeros(f_src.shape[0], f_src.shape[1], 1, 1)
        return f_src.detach().mean((2, 3), keepdim=True)

    def forward(self, step: StepData) -> dict:
        ref, out = step.ref, step.outputs
        lives = [v.live for v in step.views]
        f_ref = self._feature.from_depth_output(out)
        if f_ref is None:
            f_ref, *f_live = self._features(torch.cat([ref] + lives, 0)).float().split(ref.shape[0], 0)
        else:  # the depth net's own features: the reference's came with its depth
            f_ref = (f_ref.detach() if self.detach else f_ref).float()
            f_live = list(self._features(torch.cat(lives, 0)).float().split(ref.shape[0], 0))
        h, w = f_ref.shape[-2:]
        sx, sy = w / ref.shape[-1], h / ref.shape[-2]
        if (h, w) == tuple(out["inv_depth"].shape[-2:]):
            depth_f = out["depth"]
        else:  # depth at the feature map's resolution: resample inverse depth
            inv_f = F.interpolate(out["inv_depth"].float(), size=(h, w), mode="bilinear", align_corners=False)
            depth_f = 1.0 / (inv_f + 1e-4)
        parts, errors = {}, []
        for v, f_src in zip(step.views, f_live):
            warped, valid = step.warp(f_src, depth_f, v.T, scale_intrinsics(v.K_ref, sx, sy),
                                      scale_intrinsics(v.K_live, sx, sy), self._fill(f_src, step.out_of_view))
            synth, mask = fill_out_of_view(warped, valid, f_src, step.out_of_view)
            if self.combine == "min":
                errors.append((f_ref - synth).abs().sum(1, keepdim=True) if mask is None else
                              torch.where(mask.bool(), (f_ref - synth).abs().sum(1, keepdim=True), torch.inf))
            else:
                parts[f"fr_{v.name}"] = reconstruction_l1(f_ref, synth, mask, self.reduction)
        if self.combine == "min":
            return {"fr": min_over_views(errors, f_ref.shape[1], self.reduction)}
        total = sum(parts.values(), ref.new_zeros(()))
        parts["fr"] = total / len(step.views) if self.views == "mean" else total
        return parts


def min_over_views(errors: list, channels: int, reduction: str = "sum") -> torch.Tensor:
    """Per-pixel minimum of channel-summed errors (B, 1, H, W) over views (inf = not seen) -> scalar.

    Reduced as :func:`reconstruction_l1` reduces a ``channels``-channel error: ``sum`` over pixels
    (per image, averaged over the batch), ``mean`` per element over the pixels some view sees.
    """
    best = torch.stack(errors, 0).min(0).values
    seen = torch.isfinite(best)
    best = torch.where(seen, best, torch.zeros_like(best))
    if reduction == "sum":
        return best.sum() / best.shape[0]
    return best.sum() / (channels * seen.sum()).clamp_min(1)


class DepthSmoothness(LossTerm):
    """``ds``: edge-aware smoothness of the reference's inverse depth (:func:`edge_aware_smoothness`,
    ``loss.smoothness`` variant)."""

    def __init__(self, variant: str = "paper", reduction: str = "sum") -> None:
        super().__init__()
        self.variant, self.reduction = variant, reduction

    def forward(self, step: StepData) -> torch.Tensor:
        return edge_aware_smoothness(step.outputs["inv_depth"].float(), step.ref, self.variant, self.reduction)


def _no_options(name: str, options: dict) -> None:
    if options:
        raise ConfigError(f"loss.options.{name}.{sorted(options)[0]}: term {name!r} takes no options")


def build_ir(options: dict, context: TermContext) -> ImageReconstruction:
    _no_options("ir", options)
    return ImageReconstruction(context.config.loss.reduction)


def build_fr(options: dict, context: TermContext) -> FeatureReconstruction | None:
    """``options``: ``loss.options.fr`` (:class:`~featrecon.defaults.FeatureReconstructionOptions`)."""
    chosen = dataclasses.asdict(typed_options(FeatureReconstructionOptions, options, "loss.options.fr"))
    if context.feature is None:
        return None  # no feature in this run: no feature term
    return FeatureReconstruction(context.feature, context.config.feature.detach, context.config.loss.reduction,
                                 **chosen)


def build_ds(options: dict, context: TermContext) -> DepthSmoothness:
    _no_options("ds", options)
    return DepthSmoothness(context.config.loss.smoothness, context.config.loss.reduction)
