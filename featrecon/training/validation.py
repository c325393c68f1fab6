"""Validation on held-out frames: photometric loss, and depth metrics when ground truth exists."""
from __future__ import annotations

import numpy as np
import torch

from featrecon.evaluation.depth_metrics import CAPS, depth_to_gt_size, evaluate_depth


@torch.no_grad()
def validate(system, loader, device, max_batches: int, caps: list[str] | None = None,
             crop: str | None = None) -> dict:
    """Mean losses over ``max_batches`` batches and depth metrics (no median scaling).

    Also reports ``scale_ratio``: median over images of median(gt)/median(pred) on the
    first cap's mask -- 1.0 means the metric scale from the stereo baseline is right.
    """
    was_training = system.training
    system.eval()
    sums: dict[str, float] = {}
    n = 0
    gts, preds = [], []
    for i, batch in enumerate(loader):
        if i >= max_batches:
            break
        batch = {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in batch.items()}
        total, terms, out = system(batch)
        for k, v in {"loss": total, **terms}.items():
            sums[k] = sums.get(k, 0.0) + float(v)
        n += 1
        if "depth_gt" in batch:
            gt = batch["depth_gt"]
            preds.extend(depth_to_gt_size(out["depth"], gt))
            gts.extend(g[0].double().cpu().numpy() for g in gt)
    system.train(was_training)
    res = {k: v / max(n, 1) for k, v in sums.items()}
    if gts:
        cap_dict = {c: CAPS[c] for c in (caps or list(CAPS))}
        metrics = evaluate_depth(gts, preds, cap_dict, crop=crop)
        res["depth"] = metrics
        first_lo, first_hi = next(iter(cap_dict.values()))
        ratios = []
        for g, p in zip(gts, preds):
            m = (g > first_lo) & (g < first_hi)
            if m.any():
                ratios.append(float(np.median(g[m]) / np.median(p[m])))
        res["scale_ratio"] = float(np.median(ratios)) if ratios else None
    return res
