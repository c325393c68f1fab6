"""Depth metrics of the Eigen protocol (KITTI), numpy only.

Protocol (the paper's Section 4; the released code's tools/eval_depth.py): for every test image, at the ground truth's own
(original) resolution, keep the pixels inside the Garg crop whose gt depth lies strictly
inside ``(min, max)`` of the cap; optionally scale the prediction by
``median(gt) / median(pred)`` over those pixels (monocular models only); clamp the
prediction to ``[min, max]``; compute the seven metrics on those pixels; then average
the per-image metrics over images (not over pixels).

Depths are camera z in metres; 0 (or anything <= min) in gt means "no measurement".
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from featrecon.errors import ConfigError, DataError

if TYPE_CHECKING:
    import torch

__all__ = [
    "DEPTH_METRICS", "METRIC_LABELS", "CAPS", "depth_errors", "garg_crop_mask",
    "resize_prediction", "depth_to_gt_size", "resize_depth", "evaluate_depth", "metrics_markdown",
]

#: Metric names in the paper's column order.
DEPTH_METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
#: Column headers used in Markdown tables (same order as DEPTH_METRICS).
METRIC_LABELS = ("AbsRel", "SqRel", "RMSE", "RMSElog", "d<1.25", "d<1.25^2", "d<1.25^3")
#: Depth caps: name -> (min, max) metres. 50 m with min 1 m as the authors ran it.
CAPS = {"cap50": (1.0, 50.0), "cap80": (1e-3, 80.0)}

# Garg et al. crop as fractions of the image size: rows [top, bottom), cols [left, right).
_GARG = (0.40810811, 0.99189189, 0.03594771, 0.96405229)


def depth_errors(gt: np.ndarray, pred: np.ndarray) -> dict:
    """Seven depth metrics for the valid pixels of ONE image.

    ``gt``, ``pred``: (P,) positive depths in metres (already masked and clamped).
    Returns ``{metric: float}`` with the keys of :data:`DEPTH_METRICS`.
    """
    g = np.asarray(gt, dtype=np.float64).ravel()
    p = np.asarray(pred, dtype=np.float64).ravel()
    if g.shape != p.shape:
        raise ValueError(f"depth_errors: gt has {g.size} values, pred has {p.size}")
    if g.size == 0:
        raise ValueError("depth_errors: no valid pixels")
    ratio = np.maximum(g / p, p / g)
    diff = g - p
    return {
        "abs_rel": float(np.mean(np.abs(diff) / g)),
        "sq_rel": float(np.mean(diff**2 / g)),
        "rmse": float(np.sqrt(np.mean(diff**2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2))),
        "a1": float(np.mean(ratio < 1.25)),
        "a2": float(np.mean(ratio < 1.25**2)),
        "a3": float(np.mean(ratio < 1.25**3)),
    }


def garg_crop_mask(h: int, w: int) -> np.ndarray:
    """Boolean (h, w) mask of the Garg crop (rows 153:371, cols 44:1197 at 375x1242)."""
    top, bottom, left, right = _GARG
    mask = np.zeros((h, w), dtype=bool)
    mask[int(top * h):int(bottom * h), int(left * w):int(right * w)] = True
    return mask


def resize_prediction(pred: np.ndarray, h: int, w: int) -> np.ndarray:
    """Bilinear resize of a (h0, w0) float map to (h, w) (cv2 INTER_LINEAR) -> float32.

    Callers resize the network output to the gt's original size before
    :func:`evaluate_depth`. Resize whichever quantity the model predicts (the usual
    practice is to resize inverse depth and invert afterwards).
    """
    import cv2  # lazy: the metrics themselves need numpy only

    pred = np.asarray(pred, dtype=np.float32)
    if pred.ndim != 2:
        raise ValueError(f"resize_prediction: expected a (H, W) map, got shape {pred.shape}")
    return cv2.resize(pred, (int(w), int(h)), interpolation=cv2.INTER_LINEAR)


def depth_to_gt_size(depth: torch.Tensor, gt) -> list[np.ndarray]:
    """Predicted depth (B,1,H,W) tensor -> list of (Hg,Wg) numpy maps resized to each gt's size.

    ``gt``: the ground-truth maps (tensors or arrays, ``(..., Hg, Wg)``; sizes may differ).
    Resizing is done on inverse depth (bilinear) so that far depths are not blurred. Only the
    tensor's own methods are used: this module still imports numpy only.
    """
    return [resize_depth(d, int(g.shape[-2]), int(g.shape[-1])) for d, g in zip(depth, gt)]


def resize_depth(depth: torch.Tensor, h: int, w: int) -> np.ndarray:
    """One predicted depth map (1, H, W) tensor -> (h, w) numpy metres, resized on inverse depth
    (bilinear), the rule of :func:`depth_to_gt_size` (eval-depth) and of ``featrecon predict``."""
    inv = (1.0 / depth[0].double().clamp_min(1e-6)).cpu().numpy()
    return 1.0 / np.maximum(resize_prediction(inv, h, w), 1e-6)


def _check_caps(caps: dict) -> None:
    for name, (lo, hi) in caps.items():
        if not (0 < lo < hi):
            raise ConfigError(f"depth cap {name!r}: expected 0 < min < max, got ({lo}, {hi})")


def evaluate_depth(gt_list, pred_list, caps: dict = CAPS, crop: str | None = "garg",
                   median_scaling: bool = False) -> dict:
    """Eigen-protocol depth evaluation over a list of images.

    ``gt_list[i]``: (H_i, W_i) gt depth in metres at its original resolution, 0 = invalid.
    ``pred_list[i]``: (H_i, W_i) predicted depth in metres, ALREADY resized to the gt's
    size by the caller (see :func:`resize_prediction`).
    ``caps``: ``{name: (min, max)}``; ``crop``: ``"garg"`` or ``None`` (whole image).

    Returns ``{cap: {metric: mean over images, "n_images": used, "n_skipped": images
    without a valid pixel}}``; with ``median_scaling`` also ``"scale_ratio":
    {"median", "std", "cap"}`` (per-image ratios median(gt)/median(pred), measured
    on the mask of the first cap) and per cap ``"scale_median"``.
    """
    if crop not in ("garg", None):
        raise ConfigError(f"unknown depth crop {crop!r}; expected 'garg' or None")
    if len(gt_list) != len(pred_list):
        raise DataError(f"depth evaluation: {len(gt_list)} ground-truth maps but {len(pred_list)} predictions")
    _check_caps(caps)
    per_cap = {name: [] for name in caps}
    ratios = {name: [] for name in caps}
    skipped = {name: 0 for name in caps}
    for i, (gt, pred) in enumerate(zip(gt_list, pred_list)):
        gt = np.asarray(gt, dtype=np.float64)
        pred = np.asarray(pred, dtype=np.float64)
        if gt.ndim != 2 or gt.shape != pred.shape:
            raise DataError(f"depth evaluation: image {i}: prediction shape {pred.shape} does not match "
                            f"ground truth {gt.shape} (resize predictions to the gt size first)")
        base = garg_crop_mask(*gt.shape) if crop == "garg" else np.ones(gt.shape, dtype=bool)
        for name, (lo, hi) in caps.items():
            mask = base & (gt > lo) & (gt < hi)
            if not mask.any():
                skipped[name] += 1
                continue
            g, p = gt[mask], pred[mask]
            if not np.isfinite(p).all():
                raise DataError(f"depth evaluation: image {i}: prediction contains NaN or Inf")
            if median_scaling:
                med = np.median(p)
                if not med > 0:
                    raise DataError(f"depth evaluation: image {i}: median prediction is {med:g}, cannot scale")
                r = float(np.median(g) / med)
                ratios[name].append(r)
                p = p * r
            per_cap[name].append(depth_errors(g, np.clip(p, lo, hi)))
    out: dict = {}
    for name, rows in per_cap.items():
        res = {m: (float(np.mean([r[m] for r in rows])) if rows else None) for m in DEPTH_METRICS}
        res["n_images"] = len(rows)
        res["n_skipped"] = skipped[name]
        if median_scaling:
            res["scale_median"] = float(np.median(ratios[name])) if ratios[name] else None
        out[name] = res
    if median_scaling:
        first = next(iter(caps))
        r = np.asarray(ratios[first])
        out["scale_ratio"] = {"median": float(np.median(r)) if r.size else None,
                              "std": float(np.std(r)) if r.size else None, "cap": first}
    return out


def metrics_markdown(results, title: str | None = None, digits: int = 3) -> str:
    """Markdown table of depth metrics in paper column order.

    ``results``: a list of ``(row_name, metrics_dict)`` or an :func:`evaluate_depth`
    result (one row per cap). Rows whose dicts carry ``n_images`` get an ``images``
    column. Missing metrics print as ``-``.
    """
    if isinstance(results, dict):
        rows = [(k, v) for k, v in results.items() if k != "scale_ratio" and isinstance(v, dict)]
    else:
        rows = list(results)
    with_n = any("n_images" in m for _, m in rows)
    head = ["row", *METRIC_LABELS] + (["images"] if with_n else [])
    lines = []
    if title:
        lines += [f"### {title}", ""]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    for name, m in rows:
        cells = [str(name)]
        for k in DEPTH_METRICS:
            v = m.get(k)
            cells.append("-" if v is None else f"{v:.{digits}f}")
        if with_n:
            cells.append(str(m.get("n_images", "-")))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
