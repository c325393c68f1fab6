"""Losses of Depth-VO-Feat: masked L1 reconstruction, edge-aware smoothness, the objective.

Reductions (``reduction=``):

* ``"sum"`` -- the released Caffe code's normalisation and the paper's "sum over
  pixels": sum over C*H*W of every image, divided by the batch size only. The
  weights ``[l_ir, l_fr, l_ds] = [1, 0.1, 10]`` were tuned for these sums.
* ``"mean"`` -- a per-element mean (over valid pixels and channels). Converting
  weights: a sum term equals ``C * N_valid`` times its mean term, so the mean
  reduction matches the sum objective (up to the overall factor H*W) with weights
  ``[l_ir * 3, l_fr * C_feat, l_ds * 1]`` (masks aside), e.g. ``[3, 3.2, 10]`` for a
  32-channel feature; the smoothness term has one channel.

Out-of-view pixels (``loss.out_of_view``, applied by :func:`fill_out_of_view`): a reference
pixel that projects outside the live view has nothing to be compared with.

* ``"mean"`` (default; the released code): the tap samples the mean colour
  (``loss.fill_rgb``, Caffe's BGR mean 104, 117, 123), because Caffe warps mean-subtracted
  images with zero padding; features sample their own per-channel mean over the live map
  (zero after centring). Every pixel counts; an out-of-view pixel costs its distance from
  the mean colour, which is still more than a far depth whose tap lands inside the view
  costs, so the stereo pair's left margin is still pulled far (measured: Baseline abs rel
  0.66-0.82 at 150 iterations on the synthetic suite, against 0.24-0.29 with ``live``).
  :class:`~featrecon.training.system.DepthVOSystem` passes the fill to :func:`inverse_warp`.
* ``"zeros"``: it is compared with the zeros the bilinear sampler returns there (black in
  [0, 1] RGB). The error pulls depth at the image margins (stereo: the left margin)
  towards values that keep the tap inside the view.
* ``"ignore"``: it is masked out. This has a degenerate optimum: a pose that moves the whole
  live view out of frame leaves no valid pixel and a loss of 0, below the true pose's
  (``tests/test_losses.py`` shows it on rendered frames); a Full-NYUv2 run measured exactly
  that, its VO net drove the temporal terms to 0 within 20 steps.
* ``"live"``: it is compared with the live view's own pixel at the same place (the error of
  not warping at all). That costs as much as no motion, so leaving the frame gains nothing,
  and it gives no gradient, so it pulls on nothing.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["reconstruction_l1", "edge_aware_smoothness", "fill_out_of_view", "Objective", "REDUCTIONS",
           "OUT_OF_VIEW"]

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


@dataclass
class Objective:
    """``L = l_ir * L_ir + l_fr * L_fr + l_ds * L_ds`` (defaults [1, 0.1, 10]).

    ``L_ir`` and ``L_fr`` are sums over the synthesised views (stereo, temporal).
    """

    weights: tuple = (1.0, 0.1, 10.0)
    reduction: str = "sum"
    smoothness: str = "paper"

    def image_term(self, target, synthesised, valid=None):
        return reconstruction_l1(target, synthesised, valid, self.reduction)

    def feature_term(self, target_feat, synthesised_feat, valid=None):
        return reconstruction_l1(target_feat, synthesised_feat, valid, self.reduction)

    def smoothness_term(self, inv_depth, image):
        return edge_aware_smoothness(inv_depth, image, self.smoothness, self.reduction)

    def combine(self, terms: dict) -> torch.Tensor:
        """terms: {"ir": scalar, "fr": scalar (optional), "ds": scalar} -> weighted total."""
        l_ir, l_fr, l_ds = self.weights
        total = l_ir * terms["ir"] + l_ds * terms["ds"]
        if "fr" in terms:
            total = total + l_fr * terms["fr"]
        return total
