"""Image and depth-map files.

* RGB images: 8-bit PNG/JPEG, returned as float32 (H, W, 3) RGB in [0, 1].
* Depth maps: 16-bit PNG, value = depth in metres x 256, 0 = no depth (the KITTI
  depth-benchmark convention; representable range 1/256 m .. 255.99 m).
  TUM RGB-D depth uses a factor 5000 instead: pass ``scale=5000``.

Reads raise :class:`~featrecon.errors.DataError` naming the file; writes are atomic.
"""
from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from featrecon.errors import DataError
from featrecon.io import atomic_write_bytes

KITTI_DEPTH_SCALE = 256.0
TUM_DEPTH_SCALE = 5000.0


def _read_bytes(path: Path, what: str) -> bytes:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise DataError(f"{path}: {what} not found") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    if path.suffix.lower() == ".png" and b"IEND" not in data[-16:]:
        raise DataError(f"{path}: truncated or corrupt PNG (no IEND chunk)")
    return data


def _decode(path: Path, flags: int, what: str) -> np.ndarray:
    data = _read_bytes(path, what)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if img is None:
        raise DataError(f"{path}: cannot decode {what} (not a valid image file)")
    return img


def read_rgb(path: str | os.PathLike) -> np.ndarray:
    """Read an 8-bit colour image -> float32 (H, W, 3) RGB in [0, 1]."""
    path = Path(path)
    img = _decode(path, cv2.IMREAD_COLOR, "image")
    if img.dtype != np.uint8:
        raise DataError(f"{path}: expected an 8-bit image, got {img.dtype}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0


def encode_png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - cv2 failure
        raise DataError("PNG encoding failed")
    return buf.tobytes()


def write_rgb(path: str | os.PathLike, rgb: np.ndarray) -> None:
    """Write (H, W, 3) RGB (float in [0,1] or uint8) as 8-bit PNG, atomically."""
    if rgb.dtype != np.uint8:
        rgb = (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    atomic_write_bytes(path, encode_png(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)))


def read_depth_png(path: str | os.PathLike, scale: float = KITTI_DEPTH_SCALE) -> np.ndarray:
    """Read a 16-bit depth PNG -> float32 (H, W) metres, 0 where there is no depth."""
    path = Path(path)
    img = _decode(path, cv2.IMREAD_UNCHANGED, "depth map")
    if img.dtype != np.uint16 or img.ndim != 2:
        raise DataError(f"{path}: expected a single-channel 16-bit depth PNG, got {img.dtype} with shape {img.shape}")
    return img.astype(np.float32) / float(scale)


def write_depth_png(path: str | os.PathLike, depth: np.ndarray, scale: float = KITTI_DEPTH_SCALE) -> None:
    """Write (H, W) metres as 16-bit PNG (x scale, rounded); non-finite/<=0 -> 0 (invalid).

    Depths beyond the representable range (65535/scale) are stored as invalid.
    """
    d = np.asarray(depth, dtype=np.float64)
    q = np.where(np.isfinite(d) & (d > 0), np.round(d * scale), 0)
    q = np.where(q > 65535, 0, q).astype(np.uint16)
    atomic_write_bytes(path, encode_png(q))
