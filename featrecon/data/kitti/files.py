"""KITTI text formats: calibration files, pose files, timestamps. numpy only.

* Pose file (odometry ``poses/NN.txt``): one line per frame, 12 numbers = row-major
  3x4 ``T_world<-cam_i`` (13 numbers: a leading frame index/timestamp is dropped).
* Calibration files are ``key: v1 v2 ...`` lines (``calib.txt``,
  ``calib_cam_to_cam.txt``, ``calib_velo_to_cam.txt``); non-numeric values (such as
  ``calib_time``) are kept as strings.
* ``times.txt``: one timestamp (seconds) per line.

Every parse error raises :class:`~featrecon.errors.DataError` naming file and line.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from featrecon.errors import DataError
from featrecon.io import atomic_write_text

__all__ = [
    "read_poses", "write_poses", "poses_to_text", "read_calib", "write_calib",
    "calib_matrix", "projection_matrix", "check_stereo_pair", "read_times", "write_times",
]


def read_poses(path: str | os.PathLike, check_rigid: bool = True, tol: float = 1e-3) -> np.ndarray:
    """Read a KITTI pose file -> (N, 4, 4) float64 ``T_world<-cam``.

    Lines with 13 numbers drop the first (index or timestamp). With ``check_rigid``
    every rotation block must be orthonormal with det +1 within ``tol``.
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise DataError(f"{path}: cannot read pose file ({exc.strerror or exc})") from None
    poses = []
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            vals = [float(x) for x in line.split()]
        except ValueError:
            raise DataError(f"{path}:{i}: expected 12 numbers, found non-numeric value") from None
        if len(vals) == 13:
            vals = vals[1:]
        if len(vals) != 12:
            raise DataError(f"{path}:{i}: expected 12 (or 13) numbers per line, got {len(vals)}")
        m = np.eye(4)
        m[:3, :] = np.asarray(vals).reshape(3, 4)
        if not np.isfinite(m).all():
            raise DataError(f"{path}:{i}: NaN or Inf in pose")
        if check_rigid:
            R = m[:3, :3]
            err = np.abs(R @ R.T - np.eye(3)).max()
            if err > tol or np.linalg.det(R) < 0:
                raise DataError(f"{path}:{i}: rotation block is not orthonormal (|R R^T - I| = {err:.2g})")
        poses.append(m)
    if not poses:
        raise DataError(f"{path}: pose file is empty")
    return np.stack(poses)


def poses_to_text(poses: np.ndarray) -> str:
    """(N, 4, 4) or (N, 3, 4) -> KITTI pose-file text (12 numbers a line, %.9e)."""
    poses = np.asarray(poses, dtype=np.float64)
    rows = poses[:, :3, :4].reshape(len(poses), 12)
    return "".join(" ".join(f"{v:.9e}" for v in r) + "\n" for r in rows)


def write_poses(path: str | os.PathLike, poses: np.ndarray) -> None:
    """Write (N, 4, 4) poses as a KITTI pose file, atomically."""
    atomic_write_text(path, poses_to_text(poses))


def read_calib(path: str | os.PathLike) -> dict:
    """Parse a ``key: values`` calibration file -> {key: float ndarray or str}."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise DataError(f"{path}: cannot read calibration file ({exc.strerror or exc})") from None
    out: dict = {}
    for i, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        if ":" not in line:
            raise DataError(f"{path}:{i}: expected 'key: values', got {line.strip()[:40]!r}")
        key, val = line.split(":", 1)
        try:
            out[key.strip()] = np.array([float(x) for x in val.split()], dtype=np.float64)
        except ValueError:
            out[key.strip()] = val.strip()
    return out


def calib_matrix(calib: dict, key: str, shape: tuple, path: str | os.PathLike = "calibration") -> np.ndarray:
    """Fetch ``calib[key]`` reshaped to ``shape``; clear error if missing or mis-sized."""
    if key not in calib:
        raise DataError(f"{path}: missing key {key!r}")
    val = calib[key]
    n = int(np.prod(shape))
    if isinstance(val, str) or val.size != n:
        got = "text" if isinstance(val, str) else f"{val.size} numbers"
        raise DataError(f"{path}: key {key!r} must have {n} numbers, got {got}")
    return val.reshape(shape)


def projection_matrix(calib: dict, key: str, path: str | os.PathLike = "calibration") -> np.ndarray:
    """A 3x4 camera projection ``calib[key]`` that describes a camera: finite, focal lengths
    ``P[0,0]``, ``P[1,1]`` > 0 and ``P[2,2]`` > 0; a one-line DataError naming the file and key otherwise."""
    P = calib_matrix(calib, key, (3, 4), path)
    if not np.isfinite(P).all():
        raise DataError(f"{path}: key {key!r} has non-finite numbers")
    if not (P[0, 0] > 0 and P[1, 1] > 0 and P[2, 2] > 0):
        raise DataError(f"{path}: key {key!r} describes no camera (fx = {P[0, 0]:g}, fy = {P[1, 1]:g}, "
                        f"P[2,2] = {P[2, 2]:g}; expected fx, fy > 0 and P[2,2] = 1)")
    return P


def check_stereo_pair(P_left: np.ndarray, P_right: np.ndarray, path, left: str, right: str) -> None:
    """The rectified pair must have a baseline: ``P_right[0,3] != P_left[0,3]`` (a DataError naming both keys)."""
    b = (P_left[0, 3] - P_right[0, 3]) / P_left[0, 0]
    if not abs(b) > 1e-6:
        raise DataError(f"{path}: keys {left!r} and {right!r} give no stereo baseline ({right}[0,3] = "
                        f"{P_right[0, 3]:g} equals {left}[0,3]; expected {right}[0,3] = -fx x baseline)")


def write_calib(path: str | os.PathLike, entries: dict) -> None:
    """Write ``{key: array or str}`` as ``key: v1 v2 ...`` lines (%.12e), atomically."""
    lines = []
    for k, v in entries.items():
        if isinstance(v, str):
            lines.append(f"{k}: {v}")
        else:
            lines.append(f"{k}: " + " ".join(f"{x:.12e}" for x in np.asarray(v, dtype=np.float64).ravel()))
    atomic_write_text(path, "\n".join(lines) + "\n")


def read_times(path: str | os.PathLike) -> np.ndarray:
    """Read ``times.txt`` -> (N,) float64 seconds."""
    path = Path(path)
    try:
        lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    except OSError as exc:
        raise DataError(f"{path}: cannot read timestamps ({exc.strerror or exc})") from None
    try:
        return np.array([float(ln.split()[0]) for ln in lines], dtype=np.float64)
    except ValueError:
        raise DataError(f"{path}: expected one number per line") from None


def write_times(path: str | os.PathLike, times) -> None:
    atomic_write_text(path, "".join(f"{t:.6e}\n" for t in np.asarray(times, dtype=np.float64)))
