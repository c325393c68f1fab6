"""Depth maps as files: ``.npy`` (float32 metres), 16-bit PNG (KITTI's metres x 256, 0 = invalid,
:func:`featrecon.data.image_io.write_depth_png`) and a colourised PNG with a colour bar in metres.

The colours map *inverse* depth linearly (near = bright, the magma map), between the 1st and 99th
percentiles of the frame's depth, so that near structure is not crushed by the far range; the bar
beside the map is labelled with round depths in metres at their places on that scale.
"""
from __future__ import annotations

import io
import math
import os

import cv2
import numpy as np

from featrecon.data.image_io import encode_png, write_depth_png
from featrecon.io import atomic_write_bytes

__all__ = ["write_depth_npy", "write_depth_png", "colorize_depth", "write_depth_color", "depth_ticks", "bar_position"]

BAR_WIDTH = 16  # pixels of the colour strip
LABEL_WIDTH = 52  # pixels of its labels


def write_depth_npy(path: str | os.PathLike, depth: np.ndarray) -> None:
    """(H, W) metres -> ``.npy`` float32, atomically."""
    buf = io.BytesIO()
    np.save(buf, np.asarray(depth, dtype=np.float32))
    atomic_write_bytes(path, buf.getvalue())


def _range(depth: np.ndarray) -> tuple[float, float]:
    d = depth[np.isfinite(depth) & (depth > 0)]
    if d.size == 0:
        return 1.0, 2.0
    near, far = float(np.percentile(d, 1)), float(np.percentile(d, 99))
    if far <= near * 1.001:
        near, far = near / 1.1, far * 1.1
    return near, far


#: the bar's labels are these x 10^k metres; a narrow range falls back to tenths (1.1, 1.2, ...)
ROUND_MANTISSAS = (1, 1.5, 2, 2.5, 3, 4, 5, 6, 7, 8)
FINE_MANTISSAS = tuple(round(1 + 0.1 * i, 1) for i in range(90))


def bar_position(depth: float, near: float, far: float) -> float:
    """Where ``depth`` sits on the colour scale: 0 at ``far``, 1 at ``near`` (linear in inverse depth)."""
    return (1.0 / depth - 1.0 / far) / (1.0 / near - 1.0 / far)


def depth_ticks(near: float, far: float, n: int = 6) -> list[float]:
    """At most ``n`` round depths (:data:`ROUND_MANTISSAS` x 10^k m; tenths when fewer than three of
    those fit) within ``[near, far]``, spread evenly along the inverse-depth scale (no two closer than
    half of an even step); sorted by depth."""
    picked = _ticks(near, far, n, ROUND_MANTISSAS)
    return picked if len(picked) >= min(n, 3) else _ticks(near, far, n, FINE_MANTISSAS)


def _ticks(near: float, far: float, n: int, mantissas) -> list[float]:
    lo, hi = math.floor(math.log10(near)) - 1, math.ceil(math.log10(far)) + 1
    candidates = sorted({round(m * 10.0 ** k, 10) for k in range(lo, hi + 1) for m in mantissas
                         if near <= m * 10.0 ** k <= far})
    if not candidates:
        return []
    gap = 0.5 / max(n - 1, 1)
    picked: list[float] = []
    for i in range(n):
        target = 1.0 - i / max(n - 1, 1)
        best = min(candidates, key=lambda d: abs(bar_position(d, near, far) - target))
        if all(abs(bar_position(best, near, far) - bar_position(p, near, far)) >= gap for p in picked):
            picked.append(best)
    return sorted(picked)


def colorize_depth(depth: np.ndarray, near: float | None = None, far: float | None = None) -> np.ndarray:
    """(H, W) metres -> (H, W + bar, 3) uint8 RGB: the colour map and its bar labelled in metres.
    Invalid depth (<= 0, non-finite) is black."""
    depth = np.asarray(depth, dtype=np.float64)
    lo, hi = _range(depth)
    near, far = near or lo, far or hi
    valid = np.isfinite(depth) & (depth > 0)
    inv = np.where(valid, 1.0 / np.where(valid, depth, 1.0), 0.0)
    t = np.clip((inv - 1.0 / far) / (1.0 / near - 1.0 / far), 0.0, 1.0)  # 0 = far, 1 = near
    u8 = (t * 255.0 + 0.5).astype(np.uint8)
    rgb = cv2.cvtColor(cv2.applyColorMap(u8, cv2.COLORMAP_MAGMA), cv2.COLOR_BGR2RGB)
    rgb[~valid] = 0
    return np.concatenate([rgb, _bar(depth.shape[0], near, far)], 1)


def _bar(height: int, near: float, far: float) -> np.ndarray:
    """The colour strip (near at the top) and its labels, (height, BAR_WIDTH + LABEL_WIDTH, 3) uint8."""
    pad = 6
    rows = np.arange(height, dtype=np.float64)
    t = 1.0 - np.clip((rows - pad) / max(height - 1 - 2 * pad, 1), 0.0, 1.0)
    strip = cv2.applyColorMap((t * 255.0 + 0.5).astype(np.uint8)[:, None], cv2.COLORMAP_MAGMA)
    strip = cv2.cvtColor(np.repeat(strip, BAR_WIDTH, 1), cv2.COLOR_BGR2RGB)
    labels = np.full((height, LABEL_WIDTH, 3), 255, np.uint8)
    scale = 0.33 if height < 240 else 0.45
    for d in depth_ticks(near, far, n=max(2, min(7, height // 28))):
        y = int(round(pad + (1.0 - bar_position(d, near, far)) * (height - 1 - 2 * pad)))
        cv2.line(labels, (0, y), (4, y), (0, 0, 0), 1)
        text = f"{d:g} m"
        cv2.putText(labels, text, (6, min(max(y + 4, 9), height - 2)), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1,
                    cv2.LINE_AA)
    return np.concatenate([strip, labels], 1)


def write_depth_color(path: str | os.PathLike, depth: np.ndarray) -> None:
    """:func:`colorize_depth` as a PNG, atomically."""
    atomic_write_bytes(path, encode_png(cv2.cvtColor(colorize_depth(depth), cv2.COLOR_RGB2BGR)))
