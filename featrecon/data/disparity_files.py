"""Disparity and calibration files of stereo benchmarks: PFM (Middlebury, Scene Flow) and KITTI's
16-bit PNG disparity read and written; a stereo pair's focal length, baseline and principal-point
offset from a KITTI calibration file. Used by ``featrecon match``."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from featrecon.data.kitti.files import calib_matrix, read_calib
from featrecon.errors import DataError
from featrecon.io import atomic_write_bytes

__all__ = ["read_pfm", "write_pfm", "read_disparity", "stereo_from_calib"]


def read_pfm(path) -> np.ndarray:
    """PFM -> float32 (H, W) ("Pf") or (H, W, 3) ("PF"), rows top to bottom.

    Header: type, ``W H``, scale (negative = little endian); rows are stored bottom to top.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DataError(f"{path}: cannot read PFM file ({exc.strerror or exc})") from None
    tokens, pos = [], 0
    while len(tokens) < 4:
        while pos < len(data) and data[pos:pos + 1].isspace():
            pos += 1
        start = pos
        while pos < len(data) and not data[pos:pos + 1].isspace():
            pos += 1
        if start == pos:
            raise DataError(f"{path}: truncated PFM header")
        tokens.append(data[start:pos].decode("latin-1"))
    pos += 1  # the single whitespace after the scale
    if tokens[0] not in ("PF", "Pf"):
        raise DataError(f"{path}: not a PFM file (header {tokens[0][:8]!r}, expected PF or Pf)")
    try:
        w, h, scale = int(tokens[1]), int(tokens[2]), float(tokens[3])
    except ValueError:
        raise DataError(f"{path}: bad PFM header (width, height, scale: {' '.join(tokens[1:])})") from None
    c = 3 if tokens[0] == "PF" else 1
    n = w * h * c
    if w <= 0 or h <= 0 or scale == 0 or len(data) - pos < 4 * n:
        raise DataError(f"{path}: truncated or invalid PFM ({w}x{h}x{c} floats expected)")
    arr = np.frombuffer(data, dtype="<f4" if scale < 0 else ">f4", count=n, offset=pos)
    arr = arr.reshape(h, w, c)[::-1].astype(np.float32)
    return arr[..., 0] if c == 1 else arr


def write_pfm(path, array) -> None:
    """(H, W) or (H, W, 3) float -> PFM (little endian, scale -1, rows bottom to top), atomically."""
    a = np.asarray(array, dtype=np.float32)
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise ValueError(f"write_pfm: need (H, W) or (H, W, 3), got {a.shape}")
    head = f"{'PF' if a.ndim == 3 else 'Pf'}\n{a.shape[1]} {a.shape[0]}\n-1.0\n".encode()
    atomic_write_bytes(path, head + np.ascontiguousarray(a[::-1]).astype("<f4").tobytes())


def read_disparity(path) -> np.ndarray:
    """Disparity file -> float32 (H, W) pixels, 0 = invalid (.npy, .pfm, KITTI uint16 .png = d x 256)."""
    import cv2

    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise DataError(f"{path}: disparity file not found")
    if suffix == ".npy":
        try:
            d = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise DataError(f"{path}: not a readable .npy array ({exc})") from None
    elif suffix == ".pfm":
        d = read_pfm(path)
    elif suffix == ".png":
        d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if d is None or d.dtype != np.uint16 or d.ndim != 2:
            raise DataError(f"{path}: expected a single-channel 16-bit disparity PNG (disparity x 256)")
        d = d.astype(np.float32) / 256.0
    else:
        raise DataError(f"{path}: unknown disparity format {suffix!r} (expected .npy, .pfm or .png)")
    d = np.asarray(d, dtype=np.float32)
    if d.ndim == 3 and 1 in (d.shape[0], d.shape[-1]):  # (1, H, W) or (H, W, 1)
        d = d[0] if d.shape[0] == 1 else d[..., 0]
    if d.ndim != 2:
        raise DataError(f"{path}: disparity must be a single-channel (H, W) map, got shape {d.shape}")
    return np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)


def stereo_from_calib(path, width: int | None = None) -> tuple[float, float, float]:
    """(fx [px], baseline [m], principal-point offset cx_L - cx_R [px]) of the left colour camera
    from a KITTI calibration file.

    Odometry ``calib.txt``: P2, P3. Raw ``calib_cam_to_cam.txt``: P_rect_02/03, with fx and
    the offset scaled by ``width / S_rect_02[0]`` when the image width differs from the
    calibrated one. The offset enters the disparity (:func:`gt_disparity_from_depth`).
    """
    calib = read_calib(path)
    keys = ("P2", "P3") if "P2" in calib else ("P_rect_02", "P_rect_03")
    if keys[0] not in calib:
        raise DataError(f"{path}: no P2/P3 (calib.txt) or P_rect_02/P_rect_03 (calib_cam_to_cam.txt) entries")
    P2, P3 = (calib_matrix(calib, k, (3, 4), path) for k in keys)
    fx = float(P2[0, 0])
    if fx <= 0:
        raise DataError(f"{path}: {keys[0]}[0,0] (fx) must be positive, got {fx}")
    baseline = float(P2[0, 3] - P3[0, 3]) / fx
    if baseline <= 0:
        raise DataError(f"{path}: stereo baseline (P2[0,3] - P3[0,3]) / fx = {baseline:.4g} m, expected > 0")
    offset = float(P2[0, 2] - P3[0, 2])
    size = calib.get("S_rect_02")
    if width and keys[0] == "P_rect_02" and isinstance(size, np.ndarray) and size.size == 2 and size[0] != width:
        fx *= width / float(size[0])
        offset *= width / float(size[0])
    return fx, baseline, offset


# ------------------------------------------------------------------ figures
