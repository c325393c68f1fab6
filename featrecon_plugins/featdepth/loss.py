"""The auto-encoder's training losses (FeatDepth, Shu et al., ECCV 2020, Sec. 3.2), on features
``F (B, C, h, w)`` at stride 2 of images ``I (B, 3, H, W)``:

* reconstruction ``L_rec = mean |I_hat - I|`` (L1 over pixels and channels);
* discriminative ``L_dis = -mean_p(|dx F| e^{-|dx I|} + |dy F| e^{-|dy I|})``: large feature gradients,
  most of all where the image itself is flat, so that the feature-metric loss still has a slope
  to descend on weakly textured surfaces;
* convergent ``L_cvt = mean_p(|dxx F| + |dxy F| + |dyy F|)``: small second derivatives, a smooth
  slope that points towards the minimum from far away (a wide basin of convergence);
* scale ``L_scale = log(mean |F|)^2`` (not in FeatDepth): ``L_dis`` and ``L_cvt`` are linear in the
  feature's scale, which the decoder can undo, so without it the discriminative term is lowered
  without bound by inflating the feature. Pinning ``mean |F|`` near 1 also keeps the feature
  reconstruction loss's size comparable between features.

``|.|`` of a feature difference is averaged over channels, so the weights do not depend on C.
``I`` is taken at the feature's pixel centres (input pixel ``2j`` for feature pixel ``j``) and
its gradient averaged over the colour channels.
"""
from __future__ import annotations

import torch


def _dx(t: torch.Tensor) -> torch.Tensor:
    return t[..., :, 1:] - t[..., :, :-1]


def _dy(t: torch.Tensor) -> torch.Tensor:
    return t[..., 1:, :] - t[..., :-1, :]


def image_at_features(images: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) -> (B, 3, h, w): the input pixels the stride-2 feature pixels are centred on."""
    h, w = features.shape[-2:]
    stride_y = max(round(images.shape[-2] / h), 1)
    stride_x = max(round(images.shape[-1] / w), 1)
    return images[..., ::stride_y, ::stride_x][..., :h, :w]


def discriminative_loss(features: torch.Tensor, images: torch.Tensor) -> torch.Tensor:
    """``-mean(|dx F| exp(-|dx I|)) - mean(|dy F| exp(-|dy I|))``, a scalar (<= 0)."""
    img = image_at_features(images, features)
    wx = torch.exp(-_dx(img).abs().mean(1, keepdim=True))
    wy = torch.exp(-_dy(img).abs().mean(1, keepdim=True))
    gx = _dx(features).abs().mean(1, keepdim=True)
    gy = _dy(features).abs().mean(1, keepdim=True)
    return -((gx * wx).mean() + (gy * wy).mean())


def convergent_loss(features: torch.Tensor) -> torch.Tensor:
    """``mean |dxx F| + mean |dxy F| + mean |dyy F|``, a scalar (>= 0; 0 for a linear ramp)."""
    dx = _dx(features)
    return (_dx(dx).abs().mean() + _dy(dx).abs().mean() + _dy(_dy(features)).abs().mean())


def scale_loss(features: torch.Tensor) -> torch.Tensor:
    """``log(mean |F|)^2`` (0 when the mean magnitude is 1)."""
    return torch.log(features.abs().mean().clamp_min(1e-12)) ** 2


def autoencoder_loss(features: torch.Tensor, reconstruction: torch.Tensor, images: torch.Tensor,
                     weights) -> tuple[torch.Tensor, dict]:
    """The weighted sum and its parts as floats.

    ``weights``: an object with ``reconstruction``, ``discriminative``, ``convergent``, ``scale``
    (the ``featdepth:`` config section).
    """
    parts = {"rec": (reconstruction - images).abs().mean(), "dis": discriminative_loss(features, images),
             "cvt": convergent_loss(features), "scale": scale_loss(features)}
    total = (weights.reconstruction * parts["rec"] + weights.discriminative * parts["dis"]
             + weights.convergent * parts["cvt"] + weights.scale * parts["scale"])
    stats = {k: float(v.detach()) for k, v in parts.items()}
    stats["feature_abs"] = float(features.detach().abs().mean())
    return total, stats
