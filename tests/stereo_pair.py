"""One rectified stereo pair with its calibration, written as a KITTI-odometry sequence.

``write_stereo_pair_sequence(root, left, right, ...)`` lays out::

    root/sequences/<name>/image_2/000000.png, 000001.png   the left image (twice)
    root/sequences/<name>/image_3/000000.png, 000001.png   the right image (twice)
    root/sequences/<name>/calib.txt                         P0..P3 (P2 = P0 = left, P3 = right)
    root/sequences/<name>/times.txt                         0.0, 0.1
    root/sequences/<name>/depth_2/000001.png                ground-truth depth (optional, 16-bit x256)
    root/poses/<name>.txt                                   identity, identity

so that ``data.dataset=kitti_odometry data.root=root`` trains the stereo-only rows on it
(frame 1 is the reference; the temporal "pair" is the same frame twice, a camera at rest).

Calibration of a rectified pair: left ``P2 = [fx 0 cx 0; 0 fy cy 0; 0 0 1 0]``, right ``P3 =
[fx 0 cx_right -fx*b; ...]`` with baseline ``b`` (metres); a Middlebury-style pair whose
principal points differ (``doffs = cx_right - cx``) has depth ``Z = fx b / (d + doffs)`` for
disparity ``d = x_left - x_right``: :func:`depth_from_disparity`.

:func:`skimage_motorcycle` reads the Middlebury 2014 "Motorcycle" pair that scikit-image
ships (741x500, quarter resolution, with ground-truth disparity and the calibration stated
in ``skimage.data.stereo_motorcycle``'s documentation).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from featrecon.data.image_io import write_depth_png, write_rgb
from featrecon.data.kitti.files import write_calib, write_poses, write_times
from featrecon.errors import DataError

__all__ = ["write_stereo_pair_sequence", "depth_from_disparity", "skimage_motorcycle", "MOTORCYCLE_CALIB"]

# skimage.data.stereo_motorcycle's documented calibration (valid for its down-sampled images)
MOTORCYCLE_CALIB = {"fx": 994.978, "cx": 311.193, "cy": 254.877, "doffs": 31.086, "baseline": 0.193001}


def depth_from_disparity(disp: np.ndarray, fx: float, baseline: float, doffs: float = 0.0) -> np.ndarray:
    """(H, W) disparity in pixels -> (H, W) float32 depth in metres; non-finite or <= 0 -> 0 (invalid)."""
    d = np.asarray(disp, dtype=np.float64) + doffs
    ok = np.isfinite(d) & (d > 0)
    z = np.zeros(d.shape, np.float32)
    z[ok] = fx * baseline / d[ok]
    return z


def write_stereo_pair_sequence(root: str | os.PathLike, left: np.ndarray, right: np.ndarray, fx: float, cx: float,
                               cy: float, baseline: float, cx_right: float | None = None, fy: float | None = None,
                               depth: np.ndarray | None = None, name: str = "00") -> Path:
    """Write the pair (H, W, 3) uint8 RGB each, as described in the module docstring; returns ``root``."""
    left, right = np.asarray(left), np.asarray(right)
    if left.ndim != 3 or left.shape[2] != 3 or left.shape != right.shape or left.dtype != np.uint8:
        raise DataError(f"stereo pair: expected two (H, W, 3) uint8 images of one size, got {left.shape} "
                        f"{left.dtype} and {right.shape} {right.dtype}")
    if not baseline > 0:
        raise DataError(f"stereo pair: baseline must be > 0 metres, got {baseline}")
    fy = fx if fy is None else fy
    cx_right = cx if cx_right is None else cx_right
    root = Path(root)
    seq = root / "sequences" / name
    P_left = np.array([[fx, 0, cx, 0], [0, fy, cy, 0], [0, 0, 1, 0]], np.float64)
    P_right = np.array([[fx, 0, cx_right, -fx * baseline], [0, fy, cy, 0], [0, 0, 1, 0]], np.float64)
    for frame in (0, 1):
        write_rgb(seq / "image_2" / f"{frame:06d}.png", left)
        write_rgb(seq / "image_3" / f"{frame:06d}.png", right)
    write_calib(seq / "calib.txt", {"P0": P_left, "P1": P_right, "P2": P_left, "P3": P_right,
                                    "Tr": np.eye(4)[:3]})
    write_times(seq / "times.txt", [0.0, 0.1])
    write_poses(root / "poses" / f"{name}.txt", np.stack([np.eye(4), np.eye(4)]))
    if depth is not None:
        if depth.shape != left.shape[:2]:
            raise DataError(f"stereo pair: depth is {depth.shape}, images are {left.shape[:2]}")
        write_depth_png(seq / "depth_2" / "000001.png", depth)
    return root


def skimage_motorcycle() -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """``(left, right, depth, calib)`` of scikit-image's Middlebury Motorcycle pair (needs scikit-image).

    ``depth`` (500, 741) float32 metres from the ground-truth disparity (0 = no ground truth);
    ``calib`` = :data:`MOTORCYCLE_CALIB`.
    """
    try:
        from skimage.data import stereo_motorcycle
    except ImportError:
        raise DataError("the Motorcycle stereo pair needs scikit-image (pip install scikit-image)") from None
    left, right, disp = stereo_motorcycle()
    c = MOTORCYCLE_CALIB
    return left, right, depth_from_disparity(disp, c["fx"], c["baseline"], c["doffs"]), dict(c)
