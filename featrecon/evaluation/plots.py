"""Evaluation plots (PNG) with matplotlib (a dependency; imported lazily, when a picture is drawn).

Figures are drawn with the Agg canvas directly (no pyplot, no global backend state)
and written atomically (rendered into memory, then :func:`featrecon.io.atomic_write_bytes`).
"""
from __future__ import annotations

import io
import os

import numpy as np

from featrecon.errors import FeatreconError
from featrecon.io import atomic_write_bytes

__all__ = ["new_figure", "save_figure", "plot_trajectories", "plot_errors_by_length", "plot_depth_grid",
           "plot_cost_curves", "plot_disparity_maps"]


def new_figure(w: float, h: float):
    """A new matplotlib Figure on an Agg canvas (lazy import)."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise FeatreconError("plotting needs matplotlib (a dependency of featrecon): pip install matplotlib") from None
    fig = Figure(figsize=(w, h), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path) -> None:
    """Write ``fig`` as a PNG to ``path`` atomically (a failed write keeps the old file)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())


def plot_trajectories(gt: np.ndarray | None, pred: np.ndarray, path: str | os.PathLike,
                      title: str | None = None) -> None:
    """Top view (x right, z forward, metres) of (N, 4, 4) gt (None: none) and estimated poses -> PNG."""
    fig = new_figure(6, 6)
    ax = fig.add_subplot(1, 1, 1)
    p = np.asarray(pred)[:, :3, 3]
    if gt is not None:
        g = np.asarray(gt)[:, :3, 3]
        ax.plot(g[:, 0], g[:, 2], "r-", lw=1.5, label="ground truth")
    ax.plot(p[:, 0], p[:, 2], "b-", lw=1.0, label="estimate")
    ax.plot(p[:1, 0], p[:1, 2], "ks", ms=5, label="start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    if title:
        ax.set_title(title)
    save_figure(fig, path)


def plot_errors_by_length(per_length: dict, path: str | os.PathLike, title: str | None = None) -> None:
    """Two panels like the KITTI devkit: t_err [%] and r_err [deg/100 m] vs segment length.

    ``per_length``: ``{L: {"t_err", "r_err", "n"}}`` (keys may be strings, as after JSON);
    lengths without segments are left out.
    """
    items = sorted(((float(L), v) for L, v in per_length.items() if v.get("n")), key=lambda x: x[0])
    fig = new_figure(10, 4)
    axes = [fig.add_subplot(1, 2, i) for i in (1, 2)]
    xs = [L for L, _ in items]
    for ax, key, label in ((axes[0], "t_err", "translation error [%]"),
                           (axes[1], "r_err", "rotation error [deg/100 m]")):
        ax.plot(xs, [v[key] for _, v in items], "bo-", lw=1.5)
        ax.set_xlabel("path length [m]")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.set_ylim(bottom=0)
    if title:
        fig.suptitle(title)
    save_figure(fig, path)


def _inv(depth: np.ndarray) -> np.ndarray:
    d = np.asarray(depth, dtype=np.float64)
    return np.where(d > 0, 1.0 / np.maximum(d, 1e-9), 0.0)


def plot_depth_grid(images, preds, gts=None, path: str | os.PathLike = "depth.png",
                    cmap: str = "magma") -> None:
    """Rows of [image | predicted inverse depth | gt inverse depth] -> PNG at ``path``.

    ``images[i]``: (H, W, 3) float RGB in [0, 1]; ``preds[i]``: (h, w) depth in metres;
    ``gts[i]``: (H', W') depth with 0 = invalid, or None (column left out). Sparse gt
    (under half the pixels valid, e.g. LiDAR) is drawn as points. Prediction and gt of
    a row share one colour scale, shown by the row's colour bar (1/m): 0 to the 95th
    percentile of the gt's inverse depth when there is gt (so a wrong prediction looks
    wrong), else of the prediction's. Pixels without gt are grey ("no data"), a colour the
    scale does not use.
    """
    from matplotlib import colormaps

    n = len(images)
    if n == 0 or len(preds) != n or (gts is not None and len(gts) != n):
        raise ValueError("plot_depth_grid: need equally many (>= 1) images, predictions and gts")
    cols = 2 if gts is None else 3
    no_data = "0.6"
    cm = colormaps[cmap].with_extremes(bad=no_data)
    h0, w0 = np.asarray(images[0]).shape[:2]
    fig = new_figure(4.0 * cols + 0.8, n * (4.0 * h0 / max(w0, 1) + 0.4))  # 4 in per panel + colour bars
    for r in range(n):
        inv_p = _inv(preds[r])
        g_valid = np.asarray(gts[r], dtype=np.float64) if gts is not None else None
        ref = _inv(g_valid)[g_valid > 0] if g_valid is not None and (g_valid > 0).any() else inv_p
        vmax = float(np.percentile(ref, 95)) or 1.0
        ax = fig.add_subplot(n, cols, r * cols + 1)
        ax.imshow(np.clip(np.asarray(images[r]), 0, 1))
        ax.set_title("image" if r == 0 else "", fontsize=9)
        ax = fig.add_subplot(n, cols, r * cols + 2)
        shown = ax.imshow(inv_p, cmap=cm, vmin=0, vmax=vmax)
        ax.set_title("prediction (1/depth)" if r == 0 else "", fontsize=9)
        scaled = [ax]
        if gts is not None:
            g = np.asarray(gts[r], dtype=np.float64)
            ax = fig.add_subplot(n, cols, r * cols + 3)
            valid = g > 0
            if valid.mean() < 0.5:
                ax.imshow(np.full(g.shape, 0.6), cmap="gray", vmin=0, vmax=1)  # no data: grey
                ys, xs = np.nonzero(valid)
                ax.scatter(xs, ys, c=1.0 / g[valid], s=0.5, cmap=cm, vmin=0, vmax=vmax, linewidths=0)
                ax.set_xlim(-0.5, g.shape[1] - 0.5)
                ax.set_ylim(g.shape[0] - 0.5, -0.5)
            else:
                ax.imshow(np.ma.masked_where(~valid, _inv(g)), cmap=cm, vmin=0, vmax=vmax)
            ax.set_title("ground truth (1/depth; grey: no data)" if r == 0 else "", fontsize=9)
            scaled.append(ax)
        bar = fig.colorbar(shown, ax=scaled, fraction=0.03, pad=0.01)
        bar.set_label("1/depth (1/m)", fontsize=8)
        bar.ax.tick_params(labelsize=7)
        for ax in fig.axes[r * (cols + 1):r * (cols + 1) + cols]:
            ax.set_xticks([])
            ax.set_yticks([])
    save_figure(fig, path)


def _normalised(c: np.ndarray) -> np.ndarray:
    """Min-max normalise the finite part of one cost curve to [0, 1] (NaN elsewhere)."""
    c = np.where(np.isfinite(c), c, np.nan)
    if np.all(np.isnan(c)):
        return c
    lo, hi = np.nanmin(c), np.nanmax(c)
    return (c - lo) / (hi - lo) if hi > lo else c - lo


def plot_cost_curves(result: dict, path: str | os.PathLike, gt_disp=None, title: str | None = None) -> None:
    """One panel per pixel, one line per feature: cost (min-max normalised per curve) vs disparity.

    ``result``: :func:`match_features` output; ``gt_disp``: (H, W) gt disparity (its value at
    each pixel is drawn as a dashed vertical line, when > 0).
    """
    labels = list(result)
    pixels = result[labels[0]]["pixels"] if labels else []
    n = max(len(pixels), 1)
    cols = min(n, 4)
    rows = -(-n // cols)
    fig = new_figure(4.0 * cols, 3.0 * rows + 0.3)
    for i, (u, v) in enumerate(pixels):
        ax = fig.add_subplot(rows, cols, i + 1)
        for label in labels:
            c = result[label]["curves"][i]
            line, = ax.plot(np.arange(len(c)), _normalised(c), lw=1.3, label=label)
            d = int(np.nanargmin(np.where(np.isfinite(c), c, np.nan))) if np.isfinite(c).any() else None
            if d is not None:
                ax.plot([d], [_normalised(c)[d]], "o", ms=4, color=line.get_color())
        sub = f"pixel (u={u}, v={v})"
        if gt_disp is not None and gt_disp[v, u] > 0:
            ax.axvline(float(gt_disp[v, u]), color="k", ls="--", lw=1.0, label="ground truth")
            sub += f", gt d={float(gt_disp[v, u]):.1f}"
        ax.set_title(sub, fontsize=9)
        ax.set_xlabel("disparity [px]")
        ax.set_ylabel("matching cost (normalised)")
        ax.grid(True, alpha=0.3)
        if i == 0:
            ax.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title, y=1.0 + 0.06 / rows)
    save_figure(fig, path)


def _as_hwc(img) -> np.ndarray:
    """(H, W, 3) array, or a (3, H, W) tensor (anything with ``permute``), -> (H, W, 3) float array."""
    if hasattr(img, "permute"):
        img = img.detach().float().permute(1, 2, 0).cpu().numpy()
    return np.asarray(img, dtype=np.float32)


def plot_disparity_maps(left, result: dict, path: str | os.PathLike, gt_disp=None, valid=None,
                        max_disp: int = 64, cmap: str = "magma") -> None:
    """Rows: left image, gt disparity (if given; invalid masked), each feature's WTA disparity.

    All maps share the colour scale [0, max_disp - 1]; feature titles carry their scores.
    """
    img = _as_hwc(left)
    H, W = img.shape[:2]
    panels = [("left image", None)] + ([("ground truth", gt_disp)] if gt_disp is not None else [])
    panels += [(label, r["disparity"]) for label, r in result.items()]
    fig = new_figure(6.0, len(panels) * (6.0 * H / max(W, 1) + 0.35))
    for i, (name, disp) in enumerate(panels):
        ax = fig.add_subplot(len(panels), 1, i + 1)
        if disp is None:
            ax.imshow(np.clip(img, 0, 1))
        elif name == "ground truth":
            g = np.asarray(disp, dtype=np.float64)
            ax.imshow(np.ma.masked_where(~(g > 0) if valid is None else ~valid, g), cmap=cmap, vmin=0,
                      vmax=max_disp - 1)
        else:
            ax.imshow(np.asarray(disp), cmap=cmap, vmin=0, vmax=max_disp - 1)
            q = result[name]["quality"]
            if q is not None and q["n"]:
                name += f"  (EPE {q['epe']:.2f} px, {q['within_1px']:.1f} % <= 1 px, {q['within_3px']:.1f} % <= 3 px)"
        ax.set_title(name if i else "left image", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    save_figure(fig, path)
