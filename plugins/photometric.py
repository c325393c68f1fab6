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

Out-of-view taps follow ``loss.out_of_view`` as for ``ir`` (the synthesised views arrive
with the rule applied); ``loss.out_of_view=ignore`` masks them out of every view's error
(a pixel no view sees is then left out).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from featrecon import hookimpl
from featrecon.errors import ConfigError
from featrecon.objective import LossTerm, StepData

ERRORS = ("ssim_l1", "l1")
WINDOWS = ("box", "gaussian")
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
        ref = step.ref
        errs = [self._rho(ref, v.synth) for v in step.views]
        masks = [v.mask for v in step.views]
        if self.combine == "sum":
            parts = {f"{self.name}_{v.name}": _reduce(e, m, self.reduction, ref.shape[1])
                     for v, e, m in zip(step.views, errs, masks)}
            parts[self.name] = sum(parts.values(), ref.new_zeros(()))
            return parts
        big = torch.finfo(ref.dtype).max
        # a masked-out tap (loss.out_of_view=ignore) never wins the minimum
        errs = [e if m is None else torch.where(m, e, torch.full_like(e, big)) for e, m in zip(errs, masks)]
        candidates = list(errs)
        if self.combine == "automask":
            candidates += [self._rho(ref, v.live) for v in step.views]
        best, which = torch.stack(candidates, 0).min(0)
        seen = best < big
        parts = {self.name: _reduce(torch.where(seen, best, torch.zeros_like(best)), None if seen.all() else seen,
                                    self.reduction, ref.shape[1])}
        if self.combine == "automask":
            parts["automask_frac"] = (which >= len(errs)).float().mean().detach()
        return parts


def _factory(name: str, combine: str):
    def build(options: dict, context) -> Photometric:
        allowed = {"error", "alpha", "window"}
        unknown = sorted(set(options) - allowed)
        if unknown:
            raise ConfigError(f"loss.options.{name}.{unknown[0]}: unknown option (options: alpha, error, window)")
        error = str(options.get("error", "ssim_l1"))
        window = str(options.get("window", "box"))
        try:
            alpha = float(options.get("alpha", 0.85))
        except (TypeError, ValueError):
            alpha = -1.0
        if error not in ERRORS:
            raise ConfigError(f"loss.options.{name}.error: expected one of {', '.join(ERRORS)}, got {error!r}")
        if window not in WINDOWS:
            raise ConfigError(f"loss.options.{name}.window: expected one of {', '.join(WINDOWS)}, got {window!r}")
        if not 0.0 <= alpha <= 1.0:
            raise ConfigError(f"loss.options.{name}.alpha: expected a number in [0, 1], got {options.get('alpha')!r}")
        return Photometric(name, combine, error, alpha, window, context.config.loss.reduction)

    return build


@hookimpl
def featrecon_register_loss_terms(registry) -> None:
    registry.add("ssim_l1", _factory("ssim_l1", "sum"),
                 description="0.85 SSIM (3x3) + 0.15 L1 photometric error, summed over the views")
    registry.add("min_reprojection", _factory("min_reprojection", "min"),
                 description="per-pixel minimum photometric error over the views (occlusions)")
    registry.add("automask", _factory("automask", "automask"),
                 description="minimum reprojection that also competes with the unwarped views (masks static pixels)")
