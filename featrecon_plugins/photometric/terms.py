"""Photometric loss terms of later self-supervised methods, as loss-term plugins.

Registered through ``featrecon_register_loss_terms`` exactly as a third party's terms; use
them by name in ``loss.terms`` (usually in place of the paper's ``ir``)::

    loss: {terms: {ir: 0, min_reprojection: 1}, options: {min_reprojection: {error: ssim_l1}}}

Per-pixel error ``rho(a, b)`` (B, 1, H, W), summed over the colour channels so that the
terms sit on the scale of ``ir`` (``loss.reduction`` then sums or averages it over pixels):

* ``error: l1``: ``sum_c |a_c - b_c|`` -- ``ir``'s error;
* ``error: ssim_l1`` (default): ``sum_c alpha (1 - SSIM_c) / 2 + (1 - alpha) |a_c - b_c|``,
  ``alpha = 0.85``, SSIM over a 3x3 window (``window: box``, the later methods' choice, or
  ``gaussian``, sigma 1.5 as kornia's) with reflected borders. ``alpha = 0`` is ``l1``.

Terms:

* ``ssim_l1``: ``rho`` between the reference and every synthesised view, summed over views
  (``ir`` with the SSIM + L1 error).
* ``min_reprojection``: the per-pixel minimum of ``rho`` over the synthesised views instead of
  their sum: a pixel occluded in one live view is explained by the other.
* ``automask``: the minimum also runs over the *unwarped* live views (identity
  reprojection). Where not moving explains a pixel better than the warp (static scenes,
  objects moving with the camera), that pixel's loss is the identity error, which has no
  gradient: it is masked. Reports ``automask_frac``, the fraction of pixels masked.
* ``multiscale``: the error (``combine``: ``min`` (default), ``sum`` or ``automask``) of the
  depth net's coarser outputs (``model.scales`` 2..4), each upsampled to full resolution and
  warped again, averaged over those scales (:class:`MultiScale`).

Out-of-view taps follow ``loss.out_of_view`` as for ``ir`` (the synthesised views arrive
with the rule applied); ``loss.out_of_view=ignore`` masks them out of every view's error
(a pixel no view sees is then left out).
"""
from __future__ import annotations

import dataclasses
import math

import torch
import torch.nn.functional as F

from featrecon.config import typed_options
from featrecon.errors import ConfigError
from featrecon_plugins.photometric import MultiScaleOptions, PhotometricOptions
from featrecon.losses import fill_out_of_view
from featrecon.objective import LossTerm, StepData

_C1, _C2 = 0.01 ** 2, 0.03 ** 2


def _window(kind: str, dtype, device) -> torch.Tensor:
    """(1, 1, 3, 3) normalised window."""
    if kind == "box":
        w = torch.ones(3, 3, dtype=dtype, device=device)
    else:
        g = torch.tensor([math.exp(-(x * x) / (2 * 1.5 ** 2)) for x in (-1, 0, 1)], dtype=dtype, device=device)
        w = torch.outer(g, g)
    return (w / w.sum()).view(1, 1, 3, 3)


def ssim(a: torch.Tensor, b: torch.Tensor, window: str = "box") -> torch.Tensor:
    """Per-pixel, per-channel SSIM of images in [0, 1]: (B, C, H, W) x2 -> (B, C, H, W).

    3x3 window (``box`` or ``gaussian`` sigma 1.5), borders reflected; c1 = 0.01^2, c2 = 0.03^2.
    """
    C = a.shape[1]
    w = _window(window, a.dtype, a.device).expand(C, 1, 3, 3)

    def blur(x):
        return F.conv2d(F.pad(x, (1, 1, 1, 1), mode="reflect"), w, groups=C)

    mu_a, mu_b = blur(a), blur(b)
    var_a = blur(a * a) - mu_a * mu_a
    var_b = blur(b * b) - mu_b * mu_b
    cov = blur(a * b) - mu_a * mu_b
    return ((2 * mu_a * mu_b + _C1) * (2 * cov + _C2)) / ((mu_a ** 2 + mu_b ** 2 + _C1) * (var_a + var_b + _C2))


def photometric_error(a: torch.Tensor, b: torch.Tensor, error: str = "ssim_l1", alpha: float = 0.85,
                      window: str = "box") -> torch.Tensor:
    """``rho``: (B, C, H, W) x2 -> (B, 1, H, W), summed over channels (see the module docstring)."""
    l1 = (a - b).abs()
    if error == "l1" or alpha == 0:
        return l1.sum(1, keepdim=True)
    d = alpha * (1 - ssim(a, b, window)).clamp(0, 2) / 2 + (1 - alpha) * l1
    return d.sum(1, keepdim=True)


def _reduce(err: torch.Tensor, mask: torch.Tensor | None, reduction: str, channels: int) -> torch.Tensor:
    """(B, 1, H, W) channel-summed error (and mask) -> 0-d, as ``loss.reduction`` does for ``ir``:
    ``sum``: over pixels, per image averaged over the batch; ``mean``: per element (over the
    counted pixels and the ``channels``)."""
    B = err.shape[0]
    if mask is not None:
        err = err * mask.to(err.dtype)
    if reduction == "sum":
        return err.sum() / B
    if mask is None:
        return err.mean() / channels
    return err.sum() / (channels * mask.to(err.dtype).sum()).clamp_min(1.0)


class Photometric(LossTerm):
    """One of ``ssim_l1`` / ``min_reprojection`` / ``automask`` (``combine`` = sum | min | automask)."""

    def __init__(self, name: str, combine: str, error: str, alpha: float, window: str, reduction: str) -> None:
        super().__init__()
        self.name, self.combine = name, combine
        self.error, self.alpha, self.window, self.reduction = error, alpha, window, reduction

    def _rho(self, a, b):
        return photometric_error(a, b, self.error, self.alpha, self.window)

    def forward(self, step: StepData) -> dict:
        return self._parts(step)

    def _combined(self, step: StepData) -> torch.Tensor:
        return self._parts(step, "value")["value"]

    def _parts(self, step: StepData, name: str | None = None) -> dict:
        name = name or self.name
        ref = step.ref
        errs = [self._rho(ref, v.synth) for v in step.views]
        masks = [v.mask for v in step.views]
        if self.combine == "sum":
            parts = {f"{name}_{v.name}": _reduce(e, m, self.reduction, ref.shape[1])
                     for v, e, m in zip(step.views, errs, masks)}
            parts[name] = sum(parts.values(), ref.new_zeros(()))
            return parts
        big = torch.finfo(ref.dtype).max
        # a masked-out tap (loss.out_of_view=ignore) never wins the minimum
        errs = [e if m is None else torch.where(m, e, torch.full_like(e, big)) for e, m in zip(errs, masks)]
        candidates = list(errs)
        if self.combine == "automask":
            candidates += [self._rho(ref, v.live) for v in step.views]
        best, which = torch.stack(candidates, 0).min(0)
        seen = best < big
        parts = {name: _reduce(torch.where(seen, best, torch.zeros_like(best)), None if seen.all() else seen,
                                    self.reduction, ref.shape[1])}
        if self.combine == "automask":
            parts["automask_frac"] = (which >= len(errs)).float().mean().detach()
        return parts


class MultiScale(Photometric):
    """``multiscale``: the photometric term of the depth net's coarser outputs.

    Each coarser inverse depth of ``outputs["inv_depth_scales"]`` (``model.scales`` > 1) is
    upsampled bilinearly to full resolution, every live view is warped again with it, and
    the chosen error (``combine``: sum over views, min, or automask) is averaged over these
    scales. The full-resolution output stays with the run's other image term (``ir``,
    ``ssim_l1``, ...), so ``{ir: 0, min_reprojection: 1, multiscale: 1}`` is monodepth2-like
    over scales 0-3 (there: the mean of all four). Reports ``multiscale_s<k>`` per scale.
    """

    def forward(self, step: StepData) -> dict:
        scales = step.outputs.get("inv_depth_scales")
        if not scales or len(scales) < 2:
            raise ConfigError("loss term multiscale: the depth net has one output scale; set model.scales=2..4 "
                              "(with model.decoder=learnable)")
        size = step.ref.shape[-2:]
        parts, values = {}, []
        for k, inv in enumerate(scales[1:], start=1):
            inv_full = F.interpolate(inv.float(), size=size, mode="bilinear", align_corners=False)
            depth = 1.0 / (inv_full + 1e-4)
            views = []
            for v in step.views:
                warped, valid = step.warp(v.live, depth, v.T, v.K_ref, v.K_live, step.image_fill)
                synth, mask = fill_out_of_view(warped, valid, v.live, step.out_of_view)
                views.append(dataclasses.replace(v, warped=warped, valid=valid, synth=synth, mask=mask))
            value = self._combined(dataclasses.replace(step, views=views))
            parts[f"multiscale_s{k}"] = value
            values.append(value)
        parts["multiscale"] = sum(values) / len(values)
        return parts


def term_factory(name: str, combine: str):
    """``build(options, context) -> Photometric`` of term ``name``; ``options``: ``loss.options.<name>``
    (the hook module's ``PhotometricOptions`` / ``MultiScaleOptions``; checked and typed here)."""
    def build(options: dict, context) -> Photometric:
        cls = MultiScaleOptions if name == "multiscale" else PhotometricOptions
        options = dataclasses.asdict(typed_options(cls, options, f"loss.options.{name}"))
        error, alpha, window = options["error"], options["alpha"], options["window"]
        if not 0.0 <= alpha <= 1.0:
            raise ConfigError(f"loss.options.{name}.alpha: expected a number in [0, 1], got {alpha!r}")
        how = combine
        if name == "multiscale":
            how = options["combine"]
            if context.config.model.scales < 2:
                raise ConfigError("loss.terms.multiscale: needs model.scales=2..4 (coarser outputs of the learnable "
                                  f"decoder), got model.scales={context.config.model.scales}")
            return MultiScale(name, how, error, alpha, window, context.config.loss.reduction)
        return Photometric(name, how, error, alpha, window, context.config.loss.reduction)

    return build
