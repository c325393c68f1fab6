"""Benchmark: vectorised KITTI odometry metric vs the plain-loop reference, in one run.

Builds a smooth 4541-frame trajectory of about 3.7 km (the size of KITTI sequence 00)
and a drifting estimate of it, times :func:`kitti_odometry_errors` and
:func:`kitti_odometry_errors_loop` (best of a few repetitions each), checks they agree
and prints both times and the speed-up. Run: ``python bench/eval_vo.py``.
"""
from __future__ import annotations

import sys
import time

import numpy as np

from featrecon.evaluation.odometry import (
    chain_relative_poses, kitti_odometry_errors, kitti_odometry_errors_loop, trajectory_distances,
)


def _rot(axis: int, a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def make_trajectory(n: int = 4541, length_m: float = 3720.0, seed: int = 0):
    """Smooth car-like gt (N, 4, 4) and a drifting estimate chained from noisy relative poses."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    speed = 1.0 + 0.3 * np.sin(2 * np.pi * k / 900.0) + 0.1 * np.sin(2 * np.pi * k / 137.0)
    speed *= length_m / speed[:-1].sum()
    yaw_rate = (0.004 * np.sin(2 * np.pi * k / 1500.0) + 0.02 * np.exp(-((k % 700 - 350) / 25.0) ** 2)
                + 0.001 * np.sin(2 * np.pi * k / 61.0))
    yaw = np.cumsum(yaw_rate)
    pitch = 0.01 * np.sin(2 * np.pi * k / 400.0)
    gt = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        gt[i, :3, :3] = _rot(1, yaw[i]) @ _rot(0, pitch[i])
        if i:
            gt[i, :3, 3] = gt[i - 1, :3, 3] + speed[i - 1] * gt[i - 1, :3, 2]
    gt = np.linalg.inv(gt[0]) @ gt  # frame 0 at identity
    rel = np.linalg.inv(gt[:-1]) @ gt[1:]  # T_k->k-1
    noisy = rel.copy()
    for i in range(n - 1):
        w = rng.normal(0, 2e-4, 3) + np.array([0, 1e-4, 0])  # rad per frame, with a yaw bias
        noisy[i, :3, :3] = _rot(0, w[0]) @ _rot(1, w[1]) @ _rot(2, w[2]) @ rel[i, :3, :3]
        noisy[i, :3, 3] = rel[i, :3, 3] * (1.0 + rng.normal(0.01, 0.01)) + rng.normal(0, 0.005, 3)
    return gt, chain_relative_poses(noisy)


def _best_time(fn, reps: int):
    best, out = float("inf"), None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(reps: int = 3) -> dict:
    gt, pred = make_trajectory()
    length = float(trajectory_distances(gt)[-1])
    t_vec, r_vec = _best_time(lambda: kitti_odometry_errors(gt, pred, return_segments=True), 10 * reps)
    t_loop, r_loop = _best_time(lambda: kitti_odometry_errors_loop(gt, pred, return_segments=True), reps)
    sv, sl = r_vec["segments"], r_loop["segments"]
    same_segments = bool(np.array_equal(sv["first"], sl["first"]) and np.array_equal(sv["last"], sl["last"]))
    max_diff = max(float(np.abs(sv["t_err"] - sl["t_err"]).max()), float(np.abs(sv["r_err"] - sl["r_err"]).max()))
    agree = same_segments and max_diff < 1e-9 and r_vec["n_segments"] == r_loop["n_segments"]
    res = {
        "frames": len(gt), "length_m": length, "n_segments": r_vec["n_segments"],
        "t_err": r_vec["t_err"], "r_err": r_vec["r_err"],
        "vectorised_s": t_vec, "loop_s": t_loop, "speedup": t_loop / t_vec,
        "agree": agree, "max_abs_diff": max_diff, "target_speedup": 20.0,
    }
    print(f"eval_vo bench: {res['frames']} frames, {length:.0f} m, {res['n_segments']} segments, "
          f"t_err {res['t_err']:.3f} %, r_err {res['r_err']:.3f} deg/100m")
    print(f"  vectorised {t_vec * 1e3:.2f} ms   loop {t_loop * 1e3:.1f} ms   speed-up {res['speedup']:.1f}x "
          f"(target >= 20x)   agree {agree} (max |diff| {max_diff:.1e})")
    return res


if __name__ == "__main__":
    r = main()
    sys.exit(0 if r["agree"] else 1)
