"""PNG panels of a training step: what a person looks at to see whether training works."""
from __future__ import annotations

import os

import cv2
import numpy as np
import torch

from featrecon.io import atomic_write_bytes


def colorize(x: np.ndarray, lo: float | None = None, hi: float | None = None,
             cmap: int = cv2.COLORMAP_MAGMA) -> np.ndarray:
    """(H, W) float -> (H, W, 3) uint8 RGB colour map, robust range (1st-99th percentile)."""
    x = np.asarray(x, dtype=np.float32)
    finite = x[np.isfinite(x)]
    lo = float(np.percentile(finite, 1)) if lo is None and finite.size else (lo or 0.0)
    hi = float(np.percentile(finite, 99)) if hi is None and finite.size else (hi or 1.0)
    u8 = (np.clip((x - lo) / max(hi - lo, 1e-12), 0, 1) * 255).astype(np.uint8)
    return cv2.cvtColor(cv2.applyColorMap(u8, cmap), cv2.COLOR_BGR2RGB)


def rgb_u8(img: torch.Tensor) -> np.ndarray:
    """(3, H, W) float in [0, 1] -> (H, W, 3) uint8."""
    return (img.detach().float().clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255).astype(np.uint8)


def label_tile(tile: np.ndarray, text: str) -> np.ndarray:
    """A copy of an (H, W, 3) uint8 tile with ``text`` written in its top-left corner."""
    tile = tile.copy()
    cv2.putText(tile, text, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def training_panel(batch: dict, out: dict, step: int) -> np.ndarray:
    """Rows: [reference | inverse depth], then per synthesised view [warped | |error|]."""
    ref = batch["ref"][0]
    inv = out["inv_depth"][0, 0].detach().float().cpu().numpy()
    rows = [np.concatenate([label_tile(rgb_u8(ref), f"reference (step {step})"),
                            label_tile(colorize(inv), "predicted inverse depth")], 1)]
    for name in ("stereo", "temporal"):
        if f"warped_{name}" not in out:
            continue
        warped = out[f"warped_{name}"][0]
        err = (warped.detach().float() - ref.float()).abs().mean(0)
        err = err * out[f"valid_{name}"][0, 0].float()
        rows.append(np.concatenate([label_tile(rgb_u8(warped), f"synthesised from {name}"),
                                    label_tile(colorize(err.cpu().numpy(), 0.0, 0.3, cv2.COLORMAP_INFERNO),
                                               f"|error| {name}")], 1))
    return np.concatenate(rows, 0)


def write_png(path: str | os.PathLike, rgb: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if ok:
        atomic_write_bytes(path, buf.tobytes())
