"""Visual-odometry evaluation reports: metrics of a trajectory, JSON + Markdown + PNG files.

Used by ``featrecon eval-vo``. The pose-file mode is :func:`evaluate_pose_files`; a
checkpoint mode can produce (gt, estimate) pose arrays per sequence, call
:func:`evaluate_trajectory` on each and :func:`write_vo_report` once for all of them.
"""
from __future__ import annotations

import json
import os
import re
import sys
from pathlib import Path

import numpy as np

from featrecon.data.kitti.files import read_poses
from featrecon.errors import DataError, FeatreconError
from featrecon.evaluation import plots
from featrecon.evaluation.odometry import align_trajectory, ate, kitti_odometry_errors
from featrecon.io import atomic_write_text

__all__ = ["evaluate_trajectory", "evaluate_pose_files", "write_vo_report", "vo_markdown", "to_json"]


def evaluate_trajectory(gt: np.ndarray, pred: np.ndarray, align: str = "none") -> dict:
    """KITTI segment errors and ATE of (N, 4, 4) ``T_world<-cam`` poses.

    ``align`` ("none" | "se3" | "sim3") aligns the estimate onto the gt (Umeyama, on
    positions) before BOTH metrics; se3 leaves the KITTI errors unchanged, sim3 corrects
    the scale (for monocular methods). Metric-scale (stereo) methods use "none".
    Returns ``{"n_frames", "align", "scale", "t_err" %, "r_err" deg/100 m, "n_segments",
    "per_length", "length_m", "ate": {"rmse", "mean", "max"} m[, "message"]}``.
    """
    aligned, s, _, _ = align_trajectory(gt, pred, align)
    kitti = kitti_odometry_errors(gt, aligned)
    a = ate(gt, aligned, "none")
    out = {"n_frames": int(len(gt)), "align": align, "scale": float(s)}
    out.update(kitti)
    out["ate"] = {k: a[k] for k in ("rmse", "mean", "max")}
    return out


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "trajectory"


def evaluate_pose_files(pred_path, gt_path, out_dir=None, align: str = "none") -> dict:
    """Evaluate an estimated KITTI pose file against a ground-truth pose file.

    Both files: one line per frame, 12 numbers (row-major 3x4 ``T_world<-cam``). Raises
    DataError naming the file on malformed lines, NaN/Inf, non-rigid rotations or
    different frame counts. With ``out_dir`` the report files are written there (see
    :func:`write_vo_report`, named after the estimate's file stem). Returns the
    :func:`evaluate_trajectory` dict plus ``"pred"``, ``"gt"`` (paths) and, with
    ``out_dir``, ``"files"``.
    """
    pred_path, gt_path = Path(pred_path), Path(gt_path)
    pred = read_poses(pred_path)
    gt = read_poses(gt_path)
    if len(pred) != len(gt):
        raise DataError(f"{pred_path}: {len(pred)} poses, but ground truth {gt_path} has {len(gt)}")
    result = {"pred": str(pred_path), "gt": str(gt_path)}
    result.update(evaluate_trajectory(gt, pred, align))
    if out_dir is not None:
        name = _safe_name(pred_path.stem)
        result["files"] = write_vo_report(out_dir, [(name, result, gt, pred)])
    return result


def write_vo_report(out_dir, entries, title: str = "Odometry") -> list[str]:
    """Write the report of one or more evaluated trajectories into ``out_dir``.

    ``entries``: list of ``(name, result, gt (N,4,4), pred (N,4,4))``. Writes, atomically,
    ``vo_metrics.md`` (all entries, headed ``title``) and ``vo_metrics.json``
    (``{name: result}``) first, then the pictures: per entry ``<name>_trajectory.png`` and,
    when segments of two or more lengths exist, ``<name>_errors_by_length.png`` (one length
    is a row of the table, not a plot). A picture that cannot be drawn is named in one line
    on stderr; the results stay. Returns the written paths.
    """
    out_dir = Path(out_dir)
    md_path, json_path = out_dir / "vo_metrics.md", out_dir / "vo_metrics.json"
    atomic_write_text(md_path, vo_markdown([(n, r) for n, r, _, _ in entries], title=title))
    payload = {n: {k: v for k, v in r.items() if k != "files"} for n, r, _, _ in entries}
    atomic_write_text(json_path, to_json(payload))
    written = [str(md_path), str(json_path)]
    skipped = []
    for name, result, gt, pred in entries:
        pictures = [(out_dir / f"{name}_trajectory.png", plots.plot_trajectories, (gt, pred),
                     f"{name}: top view (x-z)")]
        if sum(1 for v in result.get("per_length", {}).values() if v.get("n")) >= 2:
            pictures.append((out_dir / f"{name}_errors_by_length.png", plots.plot_errors_by_length,
                             (result["per_length"],), f"{name}: errors by segment length"))
        for path, draw, data, caption in pictures:
            try:
                draw(*data, path, title=caption)
                written.append(str(path))
            except (FeatreconError, ImportError, OSError) as exc:
                skipped.append((path.name, " ".join(str(exc).split())))
    if skipped:
        print(f"note: pictures skipped (results written): {', '.join(n for n, _ in skipped)} ({skipped[0][1]})",
              file=sys.stderr)
    return written


def _fmt(v, digits=3):
    return "-" if v is None else f"{v:.{digits}f}"


def vo_markdown(rows, title: str | None = "Odometry") -> str:
    """Markdown tables for ``rows = [(name, evaluate_trajectory result)]``.

    A summary table (t_err %, r_err deg/100 m, ATE m, segments) and a per-length table.
    """
    lines = [f"### {title}", ""] if title else []
    lines += ["| sequence | t_err (%) | r_err (deg/100 m) | ATE (m) | align | scale | segments | frames |",
              "|---|---|---|---|---|---|---|---|"]
    for name, r in rows:
        lines.append(f"| {name} | {_fmt(r.get('t_err'), 2)} | {_fmt(r.get('r_err'), 2)} | "
                     f"{_fmt(r['ate']['rmse'], 2)} | {r['align']} | {_fmt(r['scale'], 4)} | "
                     f"{r['n_segments']} | {r['n_frames']} |")
    notes = [f"- {name}: {r['message']}" for name, r in rows if r.get("message")]
    lengths_notes = sorted({r["lengths_note"] for _, r in rows if r.get("lengths_note")})
    notes += [f"- {n}" for n in lengths_notes]
    if notes:
        lines += [""] + notes
    lengths = sorted({L for _, r in rows for L in r["per_length"]}, key=float)
    if lengths and any(r["n_segments"] for _, r in rows):
        lines += ["", "Errors by segment length (t_err % / r_err deg/100 m):", "",
                  "| sequence | " + " | ".join(f"{L} m" for L in lengths) + " |",
                  "|---|" + "---|" * len(lengths)]
        for name, r in rows:
            cells = []
            for L in lengths:
                v = r["per_length"].get(L, {})
                cells.append("-" if not v.get("n") else f"{v['t_err']:.2f} / {v['r_err']:.2f}")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, os.PathLike):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def to_json(obj) -> str:
    """JSON text (indent 2) of a result dict; numpy values become plain numbers/lists."""
    return json.dumps(obj, indent=2, default=_default) + "\n"
