"""Coloured point clouds from a depth map and intrinsics, as binary PLY.

Points are in the camera frame of the image (OpenCV convention: x right, y down, z forward,
metres): pixel ``(u, v)`` (integer pixel centres, as :func:`featrecon.geometry.backproject`) at
depth ``Z`` is ``Z * K^-1 [u, v, 1]``. The PLY is ``binary_little_endian 1.0`` with ``float x, y,
z`` and ``uchar red, green, blue`` per vertex, readable by MeshLab, CloudCompare, Open3D and
:func:`read_ply`.
"""
from __future__ import annotations

import os

import numpy as np

from featrecon.errors import DataError
from featrecon.io import atomic_write_bytes

__all__ = ["depth_to_points", "write_ply", "read_ply"]

_VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])


def depth_to_points(depth: np.ndarray, K: np.ndarray, rgb: np.ndarray | None = None,
                    max_depth: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) metres, (3, 3) K -> ``(points (N, 3) float32, colours (N, 3) uint8)`` of the valid pixels
    (finite depth > 0, and <= ``max_depth`` when given), row by row. ``rgb``: (H, W, 3) float in
    [0, 1] or uint8 (None: grey)."""
    depth = np.asarray(depth, dtype=np.float64)
    H, W = depth.shape
    valid = np.isfinite(depth) & (depth > 0)
    if max_depth is not None:
        valid &= depth <= max_depth
    v, u = np.nonzero(valid)
    z = depth[v, u]
    pix = np.stack([u.astype(np.float64), v.astype(np.float64), np.ones_like(z)], 0)
    pts = (np.linalg.inv(np.asarray(K, dtype=np.float64)) @ pix) * z
    if rgb is None:
        colours = np.full((len(z), 3), 200, np.uint8)
    else:
        rgb = np.asarray(rgb)
        if rgb.dtype != np.uint8:
            rgb = (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        colours = rgb[v, u]
    return pts.T.astype(np.float32), colours


def write_ply(path: str | os.PathLike, points: np.ndarray, colours: np.ndarray, comment: str = "") -> None:
    """(N, 3) points and (N, 3) uint8 colours -> binary little-endian PLY, atomically."""
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    colours = np.asarray(colours, dtype=np.uint8).reshape(-1, 3)
    v = np.empty(len(points), _VERTEX)
    v["x"], v["y"], v["z"] = points[:, 0], points[:, 1], points[:, 2]
    v["red"], v["green"], v["blue"] = colours[:, 0], colours[:, 1], colours[:, 2]
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {c}" for c in comment.splitlines() if c]
    lines += [f"element vertex {len(v)}", "property float x", "property float y", "property float z",
              "property uchar red", "property uchar green", "property uchar blue", "end_header"]
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode("ascii") + v.tobytes())


def read_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """A PLY of :func:`write_ply` -> ``(points (N, 3) float32, colours (N, 3) uint8)``."""
    data = open(path, "rb").read()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise DataError(f"{path}: not a PLY file")
    header = data[:end].decode("ascii", "replace").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise DataError(f"{path}: only binary little-endian PLY of featrecon's vertex layout is read")
    n = next(int(h.split()[2]) for h in header if h.startswith("element vertex"))
    v = np.frombuffer(data[end + len(b"end_header\n"):], _VERTEX, count=n)
    return np.stack([v["x"], v["y"], v["z"]], 1), np.stack([v["red"], v["green"], v["blue"]], 1)
