"""Odometry metrics: the KITTI devkit segment errors, ATE with Umeyama alignment. numpy only.

Poses are (N, 4, 4) float ``T_world<-cam_k`` (KITTI pose-file convention, frame 0 usually
the identity); positions are ``poses[:, :3, 3]`` in metres.

KITTI metric (the KITTI odometry devkit's, used in the paper's Section 4): path distances are measured on the ground
truth; for every start frame ``f = 0, step, 2 step, ...`` and every length ``L`` the end
frame ``l`` is the first frame with ``dist[l] > dist[f] + L`` (strict; no segment when
none exists); ``E = inv(inv(P_f) P_l) @ (inv(G_f) G_l)``; ``t_err = |E_t| / L`` and
``r_err = acos(clamp((trace(E_R) - 1) / 2, -1, 1)) / L``; both averaged over all
segments (all lengths pooled). Reported as % and deg / 100 m.
"""
from __future__ import annotations

import numpy as np

from featrecon.errors import DataError

__all__ = [
    "KITTI_LENGTHS", "trajectory_distances", "kitti_odometry_errors", "kitti_odometry_errors_loop",
    "ate", "umeyama", "align_trajectory", "chain_relative_poses", "check_poses",
]

KITTI_LENGTHS = (100, 200, 300, 400, 500, 600, 700, 800)
_RAD_PER_M_TO_DEG_PER_100M = 180.0 / np.pi * 100.0


def check_poses(poses, name: str = "poses", tol: float = 1e-3) -> np.ndarray:
    """Validate and return (N, 4, 4) float64 poses; (N, 3, 4) is padded.

    Raises DataError (one line, naming ``name``) on bad shape, NaN/Inf, or a rotation
    block that is not orthonormal with det +1 within ``tol``.
    """
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim != 3 or p.shape[1:] not in ((4, 4), (3, 4)) or len(p) == 0:
        raise DataError(f"{name}: expected (N, 4, 4) or (N, 3, 4) poses, got shape {p.shape}")
    if p.shape[1] == 3:
        full = np.tile(np.eye(4), (len(p), 1, 1))
        full[:, :3, :] = p
        p = full
    n = len(p)
    finite = np.isfinite(p.reshape(n, 16)).all(axis=1)
    if not finite.all():
        raise DataError(f"{name}: NaN or Inf in pose {int(np.argmin(finite))} (0-based)")
    bottom = (p[:, 3] == (0.0, 0.0, 0.0, 1.0)).all(axis=1)
    if not bottom.all():
        raise DataError(f"{name}: last row of pose {int(np.argmin(bottom))} (0-based) is not [0, 0, 0, 1]")
    R = np.ascontiguousarray(p[:, :3, :3])
    err = np.abs((R @ np.ascontiguousarray(R.transpose(0, 2, 1))).reshape(n, 9) - np.eye(3).ravel()).max(axis=1)
    badr = (err > tol) | (_det3(R) < 0)
    if badr.any():
        k = int(np.argmax(badr))
        raise DataError(f"{name}: rotation of pose {k} (0-based) is not orthonormal "
                        f"(|R R^T - I| = {err[k]:.2g}, det {_det3(R[k:k + 1])[0]:.3g})")
    return p


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of (K, 3) arrays."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=1)


def _det3(A: np.ndarray) -> np.ndarray:
    """Determinants of (K, 3, 3) matrices (triple product, elementwise: fast for many small)."""
    return (A[:, 0] * _cross(A[:, 1], A[:, 2])).sum(axis=1)


def _affine_inv(T: np.ndarray) -> np.ndarray:
    """Exact inverse of (K, 4, 4) ``[A t; 0 1]`` (any invertible A, adjugate formula)."""
    A, t = T[:, :3, :3], T[:, :3, 3]
    adj = np.stack([_cross(A[:, 1], A[:, 2]), _cross(A[:, 2], A[:, 0]), _cross(A[:, 0], A[:, 1])], axis=-1)
    det = (A[:, 0] * adj[:, :, 0]).sum(axis=1)
    Ainv = adj / det[:, None, None]
    out = np.zeros_like(T)
    out[:, :3, :3] = Ainv
    out[:, :3, 3] = -np.einsum("kij,kj->ki", Ainv, t)
    out[:, 3, 3] = 1.0
    return out


def _check_pair(gt, pred):
    gt = check_poses(gt, "ground-truth poses")
    pred = check_poses(pred, "estimated poses")
    if len(gt) != len(pred):
        raise DataError(f"ground truth has {len(gt)} poses but the estimate has {len(pred)}")
    return gt, pred


def trajectory_distances(poses) -> np.ndarray:
    """Cumulative path length (N,) in metres of (N, 4, 4) poses; ``dist[0] = 0``."""
    t = np.asarray(poses, dtype=np.float64)[:, :3, 3]
    step = np.linalg.norm(np.diff(t, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(step)])


def _summary(first, last, length, t_err, r_err, lengths, return_segments, total):
    """Pool per-segment errors (t_err unitless, r_err rad/m) into the result dict."""
    per_length = {}
    for L in lengths:
        sel = length == L
        n = int(sel.sum())
        per_length[L] = {
            "t_err": float(t_err[sel].mean() * 100.0) if n else None,
            "r_err": float(r_err[sel].mean() * _RAD_PER_M_TO_DEG_PER_100M) if n else None,
            "n": n,
        }
    n = int(len(t_err))
    out = {
        "t_err": float(t_err.mean() * 100.0) if n else None,
        "r_err": float(r_err.mean() * _RAD_PER_M_TO_DEG_PER_100M) if n else None,
        "n_segments": n,
        "per_length": per_length,
        "length_m": float(total),
    }
    if not n:
        out["message"] = (f"no evaluation segment: the ground-truth trajectory is {total:.1f} m long, "
                          f"shorter than the shortest segment length ({min(lengths)} m)")
    if return_segments:
        out["segments"] = {"first": first, "last": last, "length": length,
                           "t_err": t_err, "r_err": r_err}
    return out


def _norm_lengths(lengths, step):
    out = tuple(int(L) if float(L).is_integer() else float(L) for L in lengths)
    if not out or min(out) <= 0:
        raise ValueError(f"segment lengths must be positive, got {lengths}")
    if int(step) != step or step < 1:
        raise ValueError(f"step must be a positive integer, got {step}")
    return out


def kitti_odometry_errors(gt_poses, pred_poses, lengths=KITTI_LENGTHS, step: int = 10,
                          return_segments: bool = False) -> dict:
    """KITTI odometry errors, vectorised (no Python loop over segments).

    ``gt_poses``, ``pred_poses``: (N, 4, 4) ``T_world<-cam``. Returns ``{"t_err": %,
    "r_err": deg/100 m, "n_segments", "per_length": {L: {"t_err", "r_err", "n"}},
    "length_m"}``; with no segment t_err/r_err are None and ``"message"`` says why.
    ``return_segments`` adds raw per-segment arrays (t_err unitless, r_err rad/m).
    """
    gt, pred = _check_pair(gt_poses, pred_poses)
    lengths = _norm_lengths(lengths, step)
    dist = trajectory_distances(gt)
    starts = np.arange(0, len(gt), step)
    L = np.asarray(lengths, dtype=np.float64)
    # first frame with dist > dist[f] + L; dist is non-decreasing, so searchsorted 'right'
    ends = np.searchsorted(dist, dist[starts][:, None] + L[None, :], side="right")  # (S, M)
    valid = ends < len(gt)
    first = np.broadcast_to(starts[:, None], ends.shape)[valid]
    last = ends[valid]
    seg_len = np.broadcast_to(L[None, :], ends.shape)[valid]
    # E = inv(inv(P_f) P_l) (inv(G_f) G_l) = inv(P_l) P_f inv(G_f) G_l
    E = _affine_inv(pred[last]) @ pred[first] @ _affine_inv(gt[first]) @ gt[last]
    t_err = np.linalg.norm(E[:, :3, 3], axis=1) / seg_len
    c = np.clip((np.trace(E[:, :3, :3], axis1=1, axis2=2) - 1.0) * 0.5, -1.0, 1.0)
    r_err = np.arccos(c) / seg_len
    seg_len_idx = np.nonzero(valid)[1]  # same (row-major) order as the boolean indexing
    seg_len_out = np.asarray(lengths)[seg_len_idx]
    return _summary(first, last, seg_len_out, t_err, r_err, lengths, return_segments, dist[-1])


def kitti_odometry_errors_loop(gt_poses, pred_poses, lengths=KITTI_LENGTHS, step: int = 10,
                               return_segments: bool = False) -> dict:
    """Reference implementation: plain loops straight from the devkit definition.

    Same inputs and result as :func:`kitti_odometry_errors`; slow (linear scan for every
    segment's end frame). Used as the oracle in tests and the benchmark.
    """
    gt, pred = _check_pair(gt_poses, pred_poses)
    lengths = _norm_lengths(lengths, step)
    n = len(gt)
    dist = [0.0]
    for i in range(1, n):
        dx = gt[i, :3, 3] - gt[i - 1, :3, 3]
        dist.append(dist[-1] + float(np.sqrt(dx @ dx)))
    rows = []
    for f in range(0, n, step):
        for L in lengths:
            last = -1
            for i in range(f, n):
                if dist[i] > dist[f] + L:
                    last = i
                    break
            if last == -1:
                continue
            delta_gt = np.linalg.inv(gt[f]) @ gt[last]
            delta_pr = np.linalg.inv(pred[f]) @ pred[last]
            E = np.linalg.inv(delta_pr) @ delta_gt
            tr = E[0, 0] + E[1, 1] + E[2, 2]
            d = max(min(0.5 * (tr - 1.0), 1.0), -1.0)
            rows.append((f, last, L, float(np.linalg.norm(E[:3, 3])) / L, float(np.arccos(d)) / L))
    arr = list(zip(*rows)) if rows else [[], [], [], [], []]
    first, last, seg_len = (np.asarray(a) for a in arr[:3])
    t_err, r_err = np.asarray(arr[3], dtype=np.float64), np.asarray(arr[4], dtype=np.float64)
    return _summary(first, last, seg_len, t_err, r_err, lengths, return_segments, dist[-1])


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True):
    """Least-squares ``dst ~ s R src + t`` (Umeyama 1991). src, dst: (N, 3) -> (s, R (3,3), t (3,))."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = (xs**2).sum(1).mean()
    if var_s < 1e-12:
        raise DataError("cannot align trajectories: the estimated trajectory does not move")
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / var_s) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return s, R, t


def align_trajectory(gt_poses, pred_poses, align: str = "none"):
    """Align the estimate onto the ground truth by its positions (Umeyama).

    ``align``: ``"none"``, ``"se3"`` (rotation + translation) or ``"sim3"`` (plus scale).
    Returns ``(aligned (N, 4, 4), s, R, t)``: aligned rotations ``R @ R_k`` and positions
    ``s R p_k + t`` (rotations stay orthonormal). KITTI segment errors are unchanged by
    an se3 alignment; sim3 rescales the estimate's translations by ``s``.
    """
    if align not in ("none", "se3", "sim3"):
        raise ValueError(f"align must be 'none', 'se3' or 'sim3', got {align!r}")
    gt, pred = _check_pair(gt_poses, pred_poses)
    if align == "none":
        return pred, 1.0, np.eye(3), np.zeros(3)
    s, R, t = umeyama(pred[:, :3, 3], gt[:, :3, 3], with_scale=align == "sim3")
    out = pred.copy()
    out[:, :3, :3] = R @ pred[:, :3, :3]
    out[:, :3, 3] = s * pred[:, :3, 3] @ R.T + t
    return out, s, R, t


def ate(gt_poses, pred_poses, align: str = "none") -> dict:
    """Absolute trajectory error (RMSE of positions, metres) after optional alignment.

    ``align``: see :func:`align_trajectory`. Returns ``{"rmse", "mean", "max", "align",
    "scale"}``; ``scale`` is the Sim(3) scale applied to the estimate (1 otherwise).
    """
    aligned, s, _, _ = align_trajectory(gt_poses, pred_poses, align)
    g = np.asarray(gt_poses, dtype=np.float64)[:, :3, 3]
    err = np.linalg.norm(g - aligned[:, :3, 3], axis=1)
    return {"rmse": float(np.sqrt(np.mean(err**2))), "mean": float(err.mean()),
            "max": float(err.max()), "align": align, "scale": float(s)}


def chain_relative_poses(rel) -> np.ndarray:
    """Chain frame-to-frame poses (N-1, 4, 4) ``T_k->k-1`` into (N, 4, 4) ``T_k->0``.

    ``T_k->0 = T_k-1->0 @ T_k->k-1``, frame 0 the identity.
    """
    rel = np.asarray(rel, dtype=np.float64)
    if rel.ndim != 3 or rel.shape[1:] != (4, 4):
        raise DataError(f"relative poses: expected (N-1, 4, 4), got shape {rel.shape}")
    out = np.empty((len(rel) + 1, 4, 4))
    out[0] = np.eye(4)
    for k in range(len(rel)):
        out[k + 1] = out[k] @ rel[k]
    return out
