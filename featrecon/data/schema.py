"""The one sample schema every training dataset returns, and helpers to build it.

TRAINING SAMPLE (stereo + temporal; KITTI raw, KITTI odometry, synthetic). Each
``dataset[i]`` is a dict; the default ``torch.utils.data`` collate stacks it to a batch
(tensors gain a leading batch dim ``B``; ``meta`` strings become lists, ints tensors):

==================== ============ ===========================================================
key                  shape/dtype  meaning
==================== ============ ===========================================================
``ref``              (3,H,W) f32  I_L,t+1 in [0,1]: the reference view, depth is predicted for it
``live_stereo``      (3,H,W) f32  I_R,t+1 (right camera, same instant)
``live_temporal``    (3,H,W) f32  I_L,t (left camera, previous frame)
``K``                (3,3) f32    left intrinsics at (H,W) (pixel units of ``ref``)
``K_stereo``         (3,3) f32    right intrinsics at (H,W)
``T_ref_to_stereo``  (4,4) f32    maps left-camera points into the right camera, t ~ (-b,0,0)
``depth_gt``         (1,Hg,Wg)    optional; metres (camera z), 0 = invalid, at the dataset's
                     f32          ORIGINAL resolution (KITTI raw: projected Velodyne;
                                  odometry/synthetic: ``depth_2`` PNG when present)
``pose_gt``          (4,4) f32    optional; T_ref_to_temporal = inv(T_world_t) @ T_world_t+1
``meta``             dict         ``dataset`` str, ``sequence`` str, ``frame`` int (index of
                                  the reference frame t+1), ``size_orig`` (H0, W0)
==================== ============ ===========================================================

(H, W) = (data.height, data.width). K follows :func:`featrecon.geometry.scale_intrinsics`:
fx, cx scale by W/W0 and fy, cy by H/H0 (integer pixel centres). ``depth_gt`` has the
original size because the evaluation protocols (Garg crop, caps) are defined there; it is
left out of a sample (not set to zeros) when the dataset has none, so a batch either has it
for every item or for none.

EVAL SAMPLE (``KittiRaw(..., mode="eval")``, Eigen test frames): ``ref``, ``K``,
``depth_gt``, ``meta`` only -- no temporal neighbour is needed to evaluate depth.

PAIR SAMPLE (descriptor training; posed RGB-D, TUM): ``ref``, ``src`` (3,H,W) f32,
``depth_ref`` (1,H,W) f32 metres (0 = invalid, at (H,W)), ``K_ref``, ``K_src`` (3,3) f32,
``T_ref_to_src`` (4,4) f32 and ``meta``. The authority for it is
:mod:`featrecon.data.posed_rgbd`; :func:`validate_pair_sample` checks the same contract.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import cv2
import numpy as np
import torch

from featrecon.data.image_io import read_rgb
from featrecon.errors import DataError

__all__ = [
    "REF", "LIVE_STEREO", "LIVE_TEMPORAL", "K", "K_STEREO", "T_REF_TO_STEREO", "DEPTH_GT", "POSE_GT", "META",
    "TRAIN_KEYS", "OPTIONAL_KEYS", "EVAL_KEYS", "PAIR_KEYS", "META_KEYS",
    "validate_sample", "validate_pair_sample", "scale_K", "resize_rgb", "to_chw", "as_f32", "load_resized",
    "make_train_sample", "make_meta", "PREPARED_MANIFEST", "read_prepared",
]

REF = "ref"
LIVE_STEREO = "live_stereo"
LIVE_TEMPORAL = "live_temporal"
K = "K"
K_STEREO = "K_stereo"
T_REF_TO_STEREO = "T_ref_to_stereo"
DEPTH_GT = "depth_gt"
POSE_GT = "pose_gt"
META = "meta"

TRAIN_KEYS = (REF, LIVE_STEREO, LIVE_TEMPORAL, K, K_STEREO, T_REF_TO_STEREO, META)
OPTIONAL_KEYS = (DEPTH_GT, POSE_GT)
EVAL_KEYS = (REF, K, DEPTH_GT, META)
PAIR_KEYS = ("ref", "src", "depth_ref", "K_ref", "K_src", "T_ref_to_src", "meta")
META_KEYS = ("dataset", "sequence", "frame", "size_orig")


# ------------------------------------------------------------------------ validation

def _fail(where: str, msg: str) -> None:
    raise DataError(f"{where}: {msg}")


def _check_tensor(s: Mapping, key: str, shape: tuple, where: str) -> torch.Tensor:
    """``shape`` entries: int (exact) or None (any size)."""
    t = s.get(key)
    if not isinstance(t, torch.Tensor):
        _fail(where, f"sample[{key!r}] must be a torch.Tensor, got {type(t).__name__}")
    if t.dtype != torch.float32:
        _fail(where, f"sample[{key!r}] must be float32, got {t.dtype}")
    if t.dim() != len(shape) or any(e is not None and e != g for e, g in zip(shape, t.shape)):
        want = "(" + ",".join("*" if e is None else str(e) for e in shape) + ")"
        _fail(where, f"sample[{key!r}] must have shape {want}, got {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        _fail(where, f"sample[{key!r}] contains NaN or Inf")
    return t


def _check_image(s: Mapping, key: str, hw: tuple | None, where: str) -> torch.Tensor:
    t = _check_tensor(s, key, (3, None, None) if hw is None else (3, *hw), where)
    if t.numel() and (t.min() < 0 or t.max() > 1):
        _fail(where, f"sample[{key!r}] must lie in [0, 1], got [{t.min():.3g}, {t.max():.3g}]")
    return t


def _check_rigid(T: torch.Tensor, key: str, where: str) -> None:
    R = T[:3, :3].double()
    if (R @ R.T - torch.eye(3, dtype=R.dtype)).abs().max() > 1e-4 or torch.det(R) < 0:
        _fail(where, f"sample[{key!r}] rotation block is not a rotation")
    if (T[3] - torch.tensor([0.0, 0.0, 0.0, 1.0])).abs().max() > 1e-6:
        _fail(where, f"sample[{key!r}] last row must be [0, 0, 0, 1]")


def _check_K(s: Mapping, key: str, where: str) -> None:
    k = _check_tensor(s, key, (3, 3), where)
    if not (k[0, 0] > 0 and k[1, 1] > 0 and k[2, 2] == 1 and k[2, 0] == 0 and k[2, 1] == 0 and k[1, 0] == 0):
        _fail(where, f"sample[{key!r}] is not an intrinsics matrix [[fx,s,cx],[0,fy,cy],[0,0,1]]")


def _check_depth(s: Mapping, key: str, hw: tuple | None, where: str) -> None:
    d = _check_tensor(s, key, (1, None, None) if hw is None else (1, *hw), where)
    if (d < 0).any():
        _fail(where, f"sample[{key!r}] has negative depths (0 marks invalid)")


def _check_meta(s: Mapping, where: str) -> None:
    m = s.get(META)
    if not isinstance(m, Mapping):
        _fail(where, f"sample['meta'] must be a dict, got {type(m).__name__}")
    missing = [k for k in META_KEYS if k not in m]
    if missing:
        _fail(where, f"sample['meta'] lacks {', '.join(missing)}")
    if not isinstance(m["dataset"], str) or not isinstance(m["sequence"], str):
        _fail(where, "meta 'dataset' and 'sequence' must be str")
    if not isinstance(m["frame"], int) or isinstance(m["frame"], bool):
        _fail(where, f"meta 'frame' must be int, got {type(m['frame']).__name__}")
    so = m["size_orig"]
    if not (isinstance(so, tuple) and len(so) == 2 and all(isinstance(v, int) and v > 0 for v in so)):
        _fail(where, f"meta 'size_orig' must be a tuple (H0, W0) of positive ints, got {so!r}")


def validate_sample(sample: Mapping[str, Any], where: str = "sample", mode: str = "train") -> None:
    """Check one (un-collated) sample against the schema; raises DataError naming ``where``.

    ``mode``: ``"train"`` (training sample) or ``"eval"`` (ref + K + depth_gt + meta).
    """
    if not isinstance(sample, Mapping):
        _fail(where, f"sample must be a dict, got {type(sample).__name__}")
    keys = TRAIN_KEYS if mode == "train" else EVAL_KEYS
    missing = [k for k in keys if k not in sample]
    if missing:
        _fail(where, f"sample lacks key(s) {', '.join(missing)}")
    allowed = set(keys) | (set(OPTIONAL_KEYS) if mode == "train" else set())
    extra = sorted(set(sample) - allowed)
    if extra:
        _fail(where, f"sample has unknown key(s) {', '.join(extra)}")
    ref = _check_image(sample, REF, None, where)
    hw = tuple(ref.shape[1:])
    _check_K(sample, K, where)
    _check_meta(sample, where)
    if mode == "train":
        _check_image(sample, LIVE_STEREO, hw, where)
        _check_image(sample, LIVE_TEMPORAL, hw, where)
        _check_K(sample, K_STEREO, where)
        _check_rigid(_check_tensor(sample, T_REF_TO_STEREO, (4, 4), where), T_REF_TO_STEREO, where)
        if POSE_GT in sample:
            _check_rigid(_check_tensor(sample, POSE_GT, (4, 4), where), POSE_GT, where)
    if DEPTH_GT in sample:
        _check_depth(sample, DEPTH_GT, None, where)
        if tuple(sample[DEPTH_GT].shape[1:]) != tuple(sample[META]["size_orig"]):
            _fail(where, f"depth_gt size {tuple(sample[DEPTH_GT].shape[1:])} != meta size_orig "
                         f"{sample[META]['size_orig']}")


def validate_pair_sample(sample: Mapping[str, Any], where: str = "pair sample") -> None:
    """Check one descriptor-training pair sample (see module docstring)."""
    missing = [k for k in PAIR_KEYS if k not in sample]
    if missing:
        _fail(where, f"pair sample lacks key(s) {', '.join(missing)}")
    ref = _check_image(sample, "ref", None, where)
    _check_image(sample, "src", None, where)
    _check_depth(sample, "depth_ref", tuple(ref.shape[1:]), where)
    _check_K(sample, "K_ref", where)
    _check_K(sample, "K_src", where)
    _check_rigid(_check_tensor(sample, "T_ref_to_src", (4, 4), where), "T_ref_to_src", where)
    if not isinstance(sample["meta"], Mapping):
        _fail(where, "sample['meta'] must be a dict")


# -------------------------------------------------------------- building helpers

def scale_K(K_: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """numpy twin of :func:`featrecon.geometry.scale_intrinsics`: rows 0/1 of (3,3) or (3,4) by sx/sy."""
    return np.diag([sx, sy, 1.0]) @ np.asarray(K_, dtype=np.float64)


def resize_rgb(img: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H0,W0,3) float32 -> (height,width,3) with cv2 INTER_AREA; returned unchanged at that size."""
    if img.shape[0] == height and img.shape[1] == width:
        return img
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)


def to_chw(img: np.ndarray) -> torch.Tensor:
    """(H,W,3) float -> (3,H,W) float32 tensor, clipped to [0,1]; (H,W) depth -> (1,H,W)."""
    a = np.asarray(img, dtype=np.float32)
    if a.ndim == 2:
        return torch.from_numpy(np.ascontiguousarray(a[None]))
    return torch.from_numpy(np.ascontiguousarray(np.clip(a, 0.0, 1.0).transpose(2, 0, 1)))


def as_f32(m: np.ndarray) -> torch.Tensor:
    """numpy matrix -> float32 tensor (a copy)."""
    return torch.tensor(np.asarray(m, dtype=np.float64), dtype=torch.float32)


def load_resized(path, width: int, height: int, expect_wh: tuple | None = None, against: str = "") -> np.ndarray:
    """Read an RGB image and resize it to (height, width, 3) with INTER_AREA.

    ``expect_wh``: the (W0, H0) the calibration states; a different image size raises a
    DataError naming the image and ``against`` (the calibration file/key). An image that
    already has the target size (a ``featrecon prepare`` cache) is not resampled.
    """
    img = read_rgb(path)
    if expect_wh is not None and (img.shape[1], img.shape[0]) != tuple(expect_wh):
        raise DataError(f"{path}: image is {img.shape[1]}x{img.shape[0]} but {against} says "
                        f"{int(expect_wh[0])}x{int(expect_wh[1])}")
    return resize_rgb(img, width, height)


def make_train_sample(ref: np.ndarray, stereo: np.ndarray, temporal: np.ndarray, K_left: np.ndarray,
                      K_right: np.ndarray, T_ref_to_stereo: np.ndarray, meta: dict,
                      depth_gt: np.ndarray | None = None, pose_gt: np.ndarray | None = None) -> dict:
    """Assemble a training sample from numpy parts: images (H,W,3), K (3,3) at (H,W), T (4,4)."""
    s = {REF: to_chw(ref), LIVE_STEREO: to_chw(stereo), LIVE_TEMPORAL: to_chw(temporal),
         K: as_f32(K_left), K_STEREO: as_f32(K_right), T_REF_TO_STEREO: as_f32(T_ref_to_stereo), META: meta}
    if depth_gt is not None:
        s[DEPTH_GT] = to_chw(depth_gt)
    if pose_gt is not None:
        s[POSE_GT] = as_f32(pose_gt)
    return s


def make_meta(dataset: str, sequence: str, frame: int, size_orig: tuple) -> dict:
    return {"dataset": dataset, "sequence": str(sequence), "frame": int(frame),
            "size_orig": (int(size_orig[0]), int(size_orig[1]))}


# ------------------------------------------------------------- prepared caches

#: written by ``featrecon prepare`` at the cache root (see featrecon/cli/prepare.py)
PREPARED_MANIFEST = "featrecon_prepared.json"


def read_prepared(root) -> dict | None:
    """The ``featrecon prepare`` manifest of ``root``, or None when root is not a cache.

    Keys: ``dataset``, ``width``, ``height``, ``source`` (original data root, used for
    ground truth at the original resolution), ``sizes`` ({date or sequence: [H0, W0]}) and
    ``complete`` (False while ``prepare`` runs: such a cache is refused).
    """
    p = Path(root) / PREPARED_MANIFEST
    if not p.is_file():
        return None
    try:
        m = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise DataError(f"{p}: unreadable prepare manifest ({exc})") from None
    for key in ("dataset", "width", "height", "source", "sizes", "complete"):
        if key not in m:
            raise DataError(f"{p}: prepare manifest lacks key {key!r}")
    if not m["complete"]:
        raise DataError(f"{p}: this cache is incomplete (an interrupted 'featrecon prepare'): run it again")
    return m
