"""Stereo matching analysis of dense features (the paper's matching-cost figure).

Rectified stereo: left pixel ``(u, v)`` at disparity ``d`` matches right pixel
``(u - d, v)``; ``d = fx * b / Z`` (pixels; Z = left-camera depth in metres, b = baseline).

Features at stride ``s > 1`` are resampled to full image resolution before matching
(:func:`upsample_to_image`, bilinear), with the centre convention the trainer uses when
it scales K by ``w / W``: image pixel ``x`` reads feature coordinate ``x * w / W``
(integer pixel centres). Disparities are therefore always in full-resolution pixels.

Costs are per pixel (no window aggregation): the mean absolute difference over the
channels, i.e. the quantity a feature reconstruction loss sees. The pictures of the analysis are
:func:`featrecon.evaluation.plots.plot_cost_curves` and ``plot_disparity_maps``; the disparity
and calibration files it reads, :mod:`featrecon.data.disparity_files`.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

__all__ = [
    "cost_volume", "wta_disparity", "disparity_quality", "gt_disparity_from_depth", "matchable_mask",
    "occlusion_mask", "upsample_to_image", "extract_features", "choose_pixels", "match_features",
    "QUALITY_KEYS",
]

QUALITY_KEYS = ("epe", "within_1px", "within_3px")


def cost_volume(feat_left, feat_right, max_disp: int) -> torch.Tensor:
    """L1 matching cost (D, H, W), D = ``max_disp``: mean_c |L[c, v, u] - R[c, v, u - d]|.

    ``feat_left``, ``feat_right``: (C, H, W) tensors or arrays. Entries whose match
    ``u - d`` lies outside the right image (``u < d``) are ``+inf``. float32.
    """
    fl = torch.as_tensor(feat_left).float()
    fr = torch.as_tensor(feat_right).float()
    if fl.dim() != 3 or fl.shape != fr.shape:
        raise ValueError(f"cost_volume: need two (C, H, W) maps of one shape, got {tuple(fl.shape)}, "
                         f"{tuple(fr.shape)}")
    if max_disp < 1:
        raise ValueError(f"cost_volume: max_disp must be >= 1, got {max_disp}")
    _, H, W = fl.shape
    cost = torch.full((int(max_disp), H, W), float("inf"), dtype=torch.float32, device=fl.device)
    for d in range(min(int(max_disp), W)):
        cost[d, :, d:] = (fl[:, :, d:] - fr[:, :, : W - d]).abs().mean(0)
    return cost


def wta_disparity(cost) -> np.ndarray:
    """Winner-take-all: (D, H, W) costs -> (H, W) int64 argmin over d (first minimum on ties)."""
    return torch.as_tensor(cost).argmin(0).cpu().numpy().astype(np.int64)


def disparity_quality(pred, gt, valid) -> dict:
    """End-point error and inlier rates over ``valid`` pixels.

    ``pred``, ``gt``: (H, W) disparities in pixels; ``valid``: (H, W) bool. Returns
    ``{"epe": mean |pred - gt| [px], "within_1px": % with |pred - gt| <= 1,
    "within_3px": % with |pred - gt| <= 3, "n": number of valid pixels}``; NaN rates when
    no pixel is valid.
    """
    pred, gt, valid = (np.asarray(torch.as_tensor(x).cpu()) for x in (pred, gt, valid))
    if pred.shape != gt.shape or valid.shape != gt.shape:
        raise ValueError(f"disparity_quality: shapes differ: {pred.shape}, {gt.shape}, {valid.shape}")
    err = np.abs(pred.astype(np.float64) - gt.astype(np.float64))[valid.astype(bool)]
    if err.size == 0:
        return {"epe": float("nan"), "within_1px": float("nan"), "within_3px": float("nan"), "n": 0}
    return {"epe": float(err.mean()), "within_1px": float(100.0 * (err <= 1.0).mean()),
            "within_3px": float(100.0 * (err <= 3.0).mean()), "n": int(err.size)}


def gt_disparity_from_depth(depth, fx: float, baseline: float, offset: float = 0.0) -> np.ndarray:
    """(H, W) depth Z [m] (<= 0 or non-finite = invalid) -> disparity ``fx * b / Z + offset`` [px],
    0 where invalid. ``offset = cx_L - cx_R``: with rectified cameras whose principal points
    differ, a point at depth Z is seen at u_L - u_R = fx b / Z + (cx_L - cx_R)."""
    z = np.asarray(depth, dtype=np.float64)
    ok = np.isfinite(z) & (z > 0)
    return np.where(ok, float(fx) * float(baseline) / np.where(ok, z, 1.0) + float(offset), 0.0).astype(np.float32)


def matchable_mask(gt_disp, max_disp: int) -> np.ndarray:
    """(H, W) bool: gt finite and > 0, <= max_disp - 1 (searched) and its match ``u - d >= 0`` in the image."""
    g = np.asarray(gt_disp, dtype=np.float64)
    u = np.arange(g.shape[-1])[None, :]
    ok = np.isfinite(g) & (g > 0)
    g = np.where(ok, g, 0.0)
    return ok & (g <= max_disp - 1) & (u - g >= 0)


def occlusion_mask(gt_left, gt_right, tol: float = 1.0) -> np.ndarray:
    """(H, W) bool, True where left pixel u is visible in the right view (left-right consistency).

    ``gt_left``/``gt_right``: (H, W) disparities of each view (0 = invalid). Left pixel u
    with disparity d lands on right pixel ``round(u - d)``; it is visible when the right
    view's disparity there agrees within ``tol`` px (an occluder would be larger).
    """
    gl = np.asarray(gt_left, dtype=np.float64)
    gr = np.asarray(gt_right, dtype=np.float64)
    H, W = gl.shape
    ur = np.round(np.arange(W)[None, :] - gl).astype(np.int64)
    inside = (ur >= 0) & (ur < W) & (gl > 0)
    rows = np.broadcast_to(np.arange(H)[:, None], (H, W))
    seen = gr[rows, np.clip(ur, 0, W - 1)]
    return inside & (seen > 0) & (np.abs(seen - gl) <= tol)


def upsample_to_image(feat: torch.Tensor, size) -> torch.Tensor:
    """(B, C, h, w) at stride W/w -> (B, C, H, W): image pixel x samples feature coordinate x * w / W.

    Bilinear with integer pixel centres (``align_corners=True`` sampling), border replicated.
    """
    H, W = int(size[0]), int(size[1])
    B, C, h, w = feat.shape
    if (h, w) == (H, W):
        return feat
    ys = torch.arange(H, dtype=feat.dtype, device=feat.device) * (h / H)
    xs = torch.arange(W, dtype=feat.dtype, device=feat.device) * (w / W)
    gy = 2.0 * ys / max(h - 1, 1) - 1.0 if h > 1 else torch.zeros_like(ys)
    gx = 2.0 * xs / max(w - 1, 1) - 1.0 if w > 1 else torch.zeros_like(xs)
    grid = torch.stack(torch.meshgrid(gy, gx, indexing="ij")[::-1], -1).expand(B, H, W, 2)
    return F.grid_sample(feat, grid, mode="bilinear", padding_mode="border", align_corners=True)


def _as_chw(img) -> torch.Tensor:
    """(H, W, 3) array (as :func:`featrecon.data.image_io.read_rgb` returns) or (3, H, W) tensor -> (3, H, W)."""
    if isinstance(img, torch.Tensor):
        return img.float()
    a = np.asarray(img, dtype=np.float32)
    if a.ndim != 3 or a.shape[-1] != 3:
        raise ValueError(f"expected an (H, W, 3) image, got shape {a.shape}")
    return torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1)))


@torch.no_grad()
def extract_features(fx, left, right, device="cpu") -> tuple[torch.Tensor, torch.Tensor]:
    """Run extractor ``fx`` on both views in one batch -> two (C, H, W) maps at full resolution."""
    L, R = _as_chw(left), _as_chw(right)
    if L.shape != R.shape:
        raise ValueError(f"left and right images differ in size: {tuple(L.shape)} vs {tuple(R.shape)}")
    fx.eval()
    f = fx(torch.stack([L, R]).to(device))
    f = upsample_to_image(f.float(), L.shape[-2:])
    return f[0], f[1]


def _texture(img) -> np.ndarray:
    """(H, W) gradient magnitude of the grey image (central differences)."""
    g = _as_chw(img).mean(0).cpu().numpy().astype(np.float64)
    gx, gy = np.zeros_like(g), np.zeros_like(g)
    gx[:, 1:-1] = g[:, 2:] - g[:, :-2]
    gy[1:-1, :] = g[2:, :] - g[:-2, :]
    return np.hypot(gx, gy)


def choose_pixels(left, valid, k: int = 4, margin: int = 2) -> list[tuple[int, int]]:
    """``k`` well-spread textured pixels (u, v) among ``valid`` (H, W) bool.

    Candidates: valid pixels ``margin`` away from the border whose gradient is in the top
    30 % of the valid pixels'; then farthest-point sampling from the candidate nearest the
    image centre. Deterministic; fewer than ``k`` when there are fewer candidates.
    """
    valid = np.asarray(valid, dtype=bool)
    H, W = valid.shape
    inner = np.zeros_like(valid)
    inner[margin:H - margin, margin:W - margin] = True
    cand = valid & inner
    if not cand.any():
        return []
    tex = _texture(left)
    cand &= tex >= np.percentile(tex[cand], 70)
    vs, us = np.nonzero(cand)
    pts = np.stack([us, vs], 1).astype(np.float64)
    centre = np.array([(W - 1) / 2, (H - 1) / 2])
    chosen = [int(np.argmin(((pts - centre) ** 2).sum(1)))]
    dist = ((pts - pts[chosen[0]]) ** 2).sum(1)
    while len(chosen) < min(k, len(pts)):
        i = int(np.argmax(dist))
        chosen.append(i)
        dist = np.minimum(dist, ((pts - pts[i]) ** 2).sum(1))
    return sorted((int(us[i]), int(vs[i])) for i in chosen)


def match_features(left, right, features: dict, max_disp: int, gt_disp=None, pixels=None, valid=None,
                   device="cpu") -> dict:
    """Match ``left`` against ``right`` with every extractor in ``features`` ({label: FeatureExtractor}).

    ``left``, ``right``: (H, W, 3) float RGB in [0, 1] (or (3, H, W) tensors), rectified.
    ``gt_disp``: optional (H, W) left disparity [px], 0 = invalid. ``valid``: (H, W) bool
    pixels to score (default :func:`matchable_mask`). ``pixels``: [(u, v), ...] for the
    cost curves (default :func:`choose_pixels` on the valid pixels; with no gt, pixels
    whose disparity range lies in the image).

    Returns ``{label: {"pixels": [(u, v)], "curves": (P, D) float64 cost (inf = out of
    image), "disparity": (H, W) int64 WTA map, "quality": disparity_quality(...) or None}}``.
    """
    H, W = _as_chw(left).shape[-2:]
    if gt_disp is not None:
        gt_disp = np.asarray(gt_disp, dtype=np.float32)
        if gt_disp.shape != (H, W):
            raise ValueError(f"ground-truth disparity is {gt_disp.shape[1]}x{gt_disp.shape[0]}, images are {W}x{H}")
        if valid is None:
            valid = matchable_mask(gt_disp, max_disp)
    if pixels is None:  # prefer pixels whose whole search range lies in the image, and gt d >= 2 px
        full = np.zeros((H, W), bool)
        full[:, min(max_disp - 1, W - 1):] = True
        base = full
        if valid is not None:
            base = valid & full & (gt_disp >= 2.0) if gt_disp is not None else valid & full
            base = base if base.any() else valid
        pixels = choose_pixels(left, base)
    pixels = [(int(u), int(v)) for u, v in pixels]
    for u, v in pixels:
        if not (0 <= u < W and 0 <= v < H):
            raise ValueError(f"pixel ({u}, {v}) lies outside the {W}x{H} image")
    out = {}
    for label, fx in features.items():
        fl, fr = extract_features(fx, left, right, device)
        cost = cost_volume(fl, fr, max_disp)
        disp = wta_disparity(cost)
        curves = np.stack([cost[:, v, u].cpu().double().numpy() for u, v in pixels]) if pixels \
            else np.zeros((0, int(max_disp)))
        quality = disparity_quality(disp, gt_disp, valid) if gt_disp is not None else None
        out[label] = {"pixels": pixels, "curves": curves, "disparity": disp, "quality": quality}
        del cost, fl, fr
    return out


# ------------------------------------------------------------------ ground-truth files
