"""The loss: the descriptor's matching cost-volume along the epipolar line (design: :mod:`.trainer`).

Pure functions on tensors: pixel sampling, inverse-depth hypotheses, their projection into
the source view, the per-level cross-entropy of the true hypothesis, and the deeply
supervised total over levels.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from featrecon.errors import ConfigError
from featrecon.geometry import scale_intrinsics

COSTS = ("l1", "cosine")
SCALE_WEIGHT = 0.1  # weight of the log-scale penalty that keeps every supervised level at mean |F| ~ 1
_EPS = 1e-6


def sample_at(feat: torch.Tensor, pix: torch.Tensor) -> torch.Tensor:
    """Bilinear samples: feat (B, C, h, w), pix (B, N, 2) pixel coords (u, v) -> (B, C, N)."""
    h, w = feat.shape[-2:]
    g = torch.stack([2 * pix[..., 0] / max(w - 1, 1) - 1, 2 * pix[..., 1] / max(h - 1, 1) - 1], -1)
    return F.grid_sample(feat, g[:, None].to(feat.dtype), mode="bilinear", padding_mode="border",
                         align_corners=True)[:, :, 0]


def project_hypotheses(uv: torch.Tensor, rho: torch.Tensor, K_ref: torch.Tensor, K_src: torch.Tensor,
                       T_ref_to_src: torch.Tensor):
    """Source pixels of reference pixels at inverse depths.

    uv (B, P, 2) reference pixels, rho (B, P, D) inverse depths (1/m, 0 = infinity), K (B, 3, 3)
    at the resolution of uv / of the source, T (B, 4, 4) -> (pix (B, P, D, 2), in_front (B, P, D)).
    Uses ``X_src / depth = R K_ref^-1 [u, v, 1] + rho t`` (exact at rho = 0).
    """
    rays = torch.cat([uv, torch.ones_like(uv[..., :1])], -1) @ torch.linalg.inv(K_ref).transpose(-1, -2)
    a = rays @ T_ref_to_src[:, :3, :3].transpose(-1, -2)  # (B, P, 3)
    X = a[:, :, None, :] + rho[..., None] * T_ref_to_src[:, None, None, :3, 3]  # (B, P, D, 3)
    p = X @ K_src.transpose(-1, -2)[:, None]
    z = p[..., 2]
    return p[..., :2] / z.clamp_min(_EPS)[..., None], z > _EPS


def sample_pixels(depth: torch.Tensor, K_ref, K_src, T_ref_to_src, src_hw: tuple, n: int,
                  generator: torch.Generator):
    """Draw ``n`` reference pixels per image among those with depth > 0 whose true match lies in the source.

    depth (B, 1, H, W) -> (uv (B, n, 2) float pixel coords, depth (B, n), valid (B, n) bool).
    Uniform without replacement (``valid`` is False for fillers when fewer pixels qualify).
    """
    B, _, H, W = depth.shape
    n = min(int(n), H * W)
    v, u = torch.meshgrid(torch.arange(H, dtype=depth.dtype, device=depth.device),
                          torch.arange(W, dtype=depth.dtype, device=depth.device), indexing="ij")
    uv_all = torch.stack([u.reshape(-1), v.reshape(-1)], -1).expand(B, -1, -1)
    d_all = depth.reshape(B, -1)
    pix, front = project_hypotheses(uv_all, (1.0 / d_all.clamp_min(_EPS))[..., None], K_ref, K_src, T_ref_to_src)
    hs, ws = src_hw
    inside = front[..., 0] & (pix[..., 0, 0] >= 0) & (pix[..., 0, 0] <= ws - 1) & (pix[..., 0, 1] >= 0) \
        & (pix[..., 0, 1] <= hs - 1) & (d_all > 0)
    score = torch.rand(B, H * W, generator=generator).to(depth.device)
    idx = torch.where(inside, score, torch.full_like(score, -1.0)).topk(n, dim=1).indices
    gather = lambda t: torch.gather(t, 1, idx)  # noqa: E731
    uv = torch.stack([gather(uv_all[..., 0]), gather(uv_all[..., 1])], -1)
    return uv, gather(d_all), gather(inside)


def inverse_depth_hypotheses(depth: torch.Tensor, valid: torch.Tensor, n_hyp: int,
                             generator: torch.Generator | None = None) -> torch.Tensor:
    """(B, P) true depths -> (B, P, n_hyp) inverse depths: index 0 the truth, then D-1 bins of [0, rho_max].

    ``rho_max = 1.25 * q99`` of the valid inverse depths of each image; within each bin a
    uniform sample (``generator`` given) or the bin centre (None).
    """
    rho = 1.0 / depth.clamp_min(_EPS)
    rmax = torch.stack([torch.quantile(r[m], 0.99) if m.any() else r.new_tensor(1.0) for r, m in zip(rho, valid)])
    k = n_hyp - 1
    if generator is None:
        off = torch.full(rho.shape + (k,), 0.5)
    else:
        off = torch.rand(rho.shape + (k,), generator=generator)
    off = off.to(rho.device, rho.dtype)
    bins = (torch.arange(k, dtype=rho.dtype, device=rho.device) + off) / k * (1.25 * rmax)[:, None, None]
    return torch.cat([rho[..., None], bins], -1)


def matching_loss(f_ref, f_src, uv, rho, valid, K_ref, K_src, T, image_hw: tuple, src_hw: tuple,
                  temperature: float, min_offset_px: float, cost: str = "l1") -> dict:
    """Cost-volume cross-entropy at one level (module docstring).

    f_ref (B, C, h, w), f_src (B, C, hs, ws) descriptors; uv (B, P, 2) FULL-resolution reference
    pixels, rho (B, P, D) inverse depths (index 0 true), valid (B, P); K at full resolution;
    ``image_hw`` / ``src_hw`` the full-resolution sizes. Returns {"loss" 0-d, "correct" (N,) bool,
    "logits" (B, P, D) (-inf = excluded hypothesis), "ok" (B, P) pixels that count}.
    """
    if cost not in COSTS:
        raise ConfigError(f"descriptor cost must be one of {', '.join(COSTS)}, got {cost!r}")
    (h, w), (hs, ws) = f_ref.shape[-2:], f_src.shape[-2:]
    sx, sy, sxs, sys_ = w / image_hw[1], h / image_hw[0], ws / src_hw[1], hs / src_hw[0]
    uv_l = uv * uv.new_tensor([sx, sy])
    pix, front = project_hypotheses(uv_l, rho, scale_intrinsics(K_ref, sx, sy), scale_intrinsics(K_src, sxs, sys_), T)
    inside = front & (pix[..., 0] >= 0) & (pix[..., 0] <= ws - 1) & (pix[..., 1] >= 0) & (pix[..., 1] <= hs - 1)
    true_ok = valid & inside[..., 0]
    far = (pix - pix[..., :1, :]).norm(dim=-1) >= min_offset_px
    allowed = torch.cat([true_ok[..., None], (inside & far)[..., 1:]], -1)
    ok = true_ok & allowed[..., 1:].any(-1)
    B, P, D = rho.shape
    a = sample_at(f_ref, uv_l)  # (B, C, P)
    b = sample_at(f_src, pix.reshape(B, P * D, 2)).reshape(B, -1, P, D)
    if cost == "l1":
        scale = (a.abs().mean(1) * ok).sum() / ok.sum().clamp_min(1) + 1e-8
        c = (a[..., None] - b).abs().mean(1) / scale
    else:
        c = 1 - (F.normalize(a, dim=1)[..., None] * F.normalize(b, dim=1)).sum(1)
    logits = (-c / temperature).masked_fill(~allowed, float("-inf"))
    sel = logits[ok]  # (N, D)
    loss = -torch.log_softmax(sel, -1)[:, 0].mean() if len(sel) else logits.new_zeros(()) + 0 * a.sum()
    correct = sel[:, 0] > sel[:, 1:].max(-1).values
    return {"loss": loss, "correct": correct, "logits": logits, "ok": ok}


def descriptor_loss(levels_ref: list, levels_src: list, batch: dict, cfg, generator: torch.Generator | None,
                    cost: str = "l1", scale_weight: float = SCALE_WEIGHT):
    """Deeply supervised loss over ``cfg.levels`` (:class:`.config.DescriptorConfig`) -> (loss 0-d, stats {name: float}).

    ``levels_ref`` / ``levels_src``: fine-to-coarse maps (``forward_levels``); ``batch``: a
    collated pair batch. ``generator`` draws pixels and jitters hypotheses (None: a fixed
    generator and bin centres, for reproducible validation). loss = mean over the levels that
    have countable pixels of the matching cross-entropy + ``scale_weight`` * mean over levels of ``log(mean |F_l|)^2``.
    Stats: ``match``, ``scale_reg`` and per supervised level ``loss_l{k}`` (cross-entropy),
    ``acc_l{k}`` (None without pixels), ``n_l{k}`` (pixels counted), ``scale_l{k}`` (mean |F_l|).
    """
    depth, K_ref, K_src, T = batch["depth_ref"], batch["K_ref"], batch["K_src"], batch["T_ref_to_src"]
    hw, src_hw = tuple(batch["ref"].shape[-2:]), tuple(batch["src"].shape[-2:])
    g = generator if generator is not None else torch.Generator().manual_seed(int(cfg.seed) + 7919)
    uv, d, valid = sample_pixels(depth, K_ref, K_src, T, src_hw, cfg.pixels, g)
    rho = inverse_depth_hypotheses(d, valid, cfg.hypotheses, generator)
    match, reg, used, stats = 0.0, 0.0, 0, {}
    for lvl in cfg.levels:
        fr, fs = levels_ref[lvl], levels_src[lvl]
        r = matching_loss(fr, fs, uv, rho, valid, K_ref, K_src, T, hw, src_hw, cfg.temperature,
                          cfg.min_offset_px, cost)
        mag = 0.5 * (fr.abs().mean() + fs.abs().mean())
        n = int(r["correct"].numel())
        match, reg, used = match + r["loss"], reg + torch.log(mag + 1e-12) ** 2, used + (n > 0)
        stats.update({f"loss_l{lvl}": float(r["loss"].detach()), f"n_l{lvl}": n, f"scale_l{lvl}": float(mag.detach()),
                      f"acc_l{lvl}": float(r["correct"].float().mean()) if n else None})
    match, reg = match / max(used, 1), reg / len(cfg.levels)  # levels without a countable pixel add 0
    stats.update({"match": float(match.detach()), "scale_reg": float(reg.detach())})
    return match + scale_weight * reg, stats
