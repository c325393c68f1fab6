"""Depth evaluation of a trained checkpoint (``featrecon eval-depth``).

The networks and the data settings come from the checkpoint alone
(:func:`featrecon.models.loading.load_trained`); ``dataset`` / ``data_root`` /
``split_file`` and ``--set data.*|eval.*`` overrides change where the test frames come
from. Protocol (the paper's Section 4; the released code's tools/eval_depth.py):

1. the depth net runs on every test image at the network resolution (``data.height x
   data.width`` of the checkpoint);
2. the predicted INVERSE depth is resized bilinearly to the ground truth's original
   resolution and inverted (:func:`featrecon.evaluation.depth_metrics.depth_to_gt_size`);
3. :func:`featrecon.evaluation.depth_metrics.evaluate_depth` per image, for every cap of
   ``eval.caps``, averaged over images.

Data: ``dataset`` / ``data_root`` go through :func:`resolve_for_eval`: a data root given
without a dataset is read as the checkpoint's dataset when the folder looks like it, else as
the registered dataset whose layout it has (:func:`featrecon.data.detect.resolve_dataset`);
the dataset must declare ground-truth depth (``depth_gt`` capability) and the triplet schema.

Crop: the dataset's ``eval_crop`` capability: ``"garg"`` (the KITTI datasets: the crop
is defined for KITTI's camera geometry and LiDAR coverage) uses ``eval.crop`` (default
garg), ``"none"`` (``synthetic``: dense ground truth over the whole image; any dataset
that does not say otherwise) evaluates the whole image; ``crop=`` or ``--set
eval.crop=...`` overrides. No median scaling by default (stereo-trained models are
metric); with it the per-image ratios median(gt)/median(pred) are reported (median and std).

Output files in ``out_dir`` (all atomic): ``metrics.json`` (the returned dict),
``metrics.md`` (paper column order, one row per cap), ``per_image.csv`` (metrics of every
image and cap), ``depth_grid.png`` (image / prediction / gt for ``eval.grid_frames``
frames) and, with ``save_predictions``, ``predictions.npz`` (``depth`` (N, h, w) float32
metres at the network resolution, ``sequence`` (N,) str, ``frame`` (N,) int).
"""
from __future__ import annotations

import io
import sys
from pathlib import Path

import numpy as np
import torch

from featrecon.config import apply_override, parse_override, validate
from featrecon.data.capabilities import capabilities, require
from featrecon.data.detect import resolve_dataset
from featrecon.data.loader import SignalSafeDataLoader, build_dataset
from featrecon.errors import ConfigError, DataError, FeatreconError
from featrecon.evaluation import plots
from featrecon.evaluation.depth_metrics import CAPS, DEPTH_METRICS, depth_to_gt_size, evaluate_depth, metrics_markdown
from featrecon.evaluation.vo_report import to_json
from featrecon.io import atomic_write_bytes, atomic_write_text, check_output_dir, staged_dir
from featrecon.models.loading import load_trained
from featrecon.plugins import plugin_context

__all__ = ["evaluate_depth_checkpoint", "load_for_eval", "resolve_for_eval", "default_crop", "PER_IMAGE_FIELDS"]

#: columns of ``per_image.csv`` after ``index, sequence, frame, cap``
PER_IMAGE_FIELDS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "scale")
_OVERRIDABLE = ("data.", "eval.")
OWNER = "eval-depth"  # the output folder's marker (featrecon.io.staged_dir)


def load_for_eval(ckpt, device="cpu", overrides=None, dataset=None, data_root=None, split_file=None):
    """Networks + config of a checkpoint, with the evaluation's data changes applied.

    ``overrides``: ``["key=value", ...]`` (as ``--set``) on the stored config; only
    ``data.*`` and ``eval.*`` keys (the networks are fixed by the checkpoint).
    Returns ``(cfg, depth_net, vo_net or None, explicit_keys)``.
    """
    trained = load_trained(ckpt, device=device)
    cfg, depth_net, vo_net = trained.cfg, trained.depth_net, trained.vo_net
    explicit: set = set()
    for text in overrides or []:
        if not parse_override(text)[0].startswith(_OVERRIDABLE):
            raise ConfigError(f"--set {text}: only data.* and eval.* can be changed when evaluating "
                              f"{ckpt} (the networks come from the checkpoint)")
        apply_override(cfg, text, explicit)  # the same grammar as train's --set
    if dataset is not None:
        cfg.data.dataset = str(dataset)
        explicit.add("data.dataset")
    if data_root is not None:
        cfg.data.root = str(data_root)
        explicit.add("data.root")
    if split_file is not None:
        cfg.data.split = str(split_file)
        explicit.add("data.split")
    validate(cfg)
    return cfg, depth_net, vo_net, explicit


def resolve_for_eval(cfg, explicit, command: str, needs=(), plugins=None):
    """Check / choose ``cfg.data.dataset`` for an evaluation command -> the loaded Plugins.

    A data root given explicitly (``data.root`` in ``explicit``) goes through
    :func:`featrecon.data.detect.resolve_dataset` (the checkpoint's dataset is kept when
    the folder looks like it); then every capability of ``needs`` is required
    (:func:`featrecon.data.capabilities.require`: one-line ConfigError naming the command).
    """
    if plugins is None:
        plugins = plugin_context()
    resolve_dataset(plugins.datasets, cfg.data, "data.dataset" in explicit, "data.root" in explicit,
                    choose="--dataset NAME")
    for what in needs:
        require(plugins.datasets, cfg.data.dataset, what, command)
    return plugins


def default_crop(cfg, explicit=frozenset(), registry=None) -> str:
    """``eval.crop`` when set explicitly; else the dataset's ``eval_crop`` capability: ``"none"``,
    or ``"garg"`` = the configured ``eval.crop`` (default garg).

    ``registry``: the DatasetRegistry (or Plugins) to ask (default: the process's, ``plugin_context()``).
    """
    if "eval.crop" in explicit:
        return cfg.eval.crop
    if registry is None:
        registry = plugin_context()
    return "none" if capabilities(registry, cfg.data.dataset).eval_crop == "none" else cfg.eval.crop


def _caps(cfg) -> dict:
    unknown = [c for c in cfg.eval.caps if c not in CAPS]
    if unknown or not cfg.eval.caps:
        raise ConfigError(f"eval.caps: unknown or empty cap list {cfg.eval.caps} (known: {', '.join(CAPS)})")
    return {c: CAPS[c] for c in cfg.eval.caps}


def _collate(samples: list) -> dict:
    """Stack ``ref``; keep ``depth_gt`` (original sizes may differ) and ``meta`` as lists."""
    return {"ref": torch.stack([s["ref"] for s in samples]),
            "depth_gt": [s.get("depth_gt") for s in samples],
            "meta": [s["meta"] for s in samples]}


def _aggregate(per_image: list, caps: dict, median_scaling: bool) -> dict:
    """Per-image :func:`evaluate_depth` results -> the over-images means (same as one call)."""
    out: dict = {}
    for cap in caps:
        rows = [r[cap] for r in per_image if r[cap]["n_images"]]
        res = {m: (float(np.mean([r[m] for r in rows])) if rows else None) for m in DEPTH_METRICS}
        res["n_images"] = len(rows)
        res["n_skipped"] = len(per_image) - len(rows)
        if median_scaling:
            res["scale_median"] = float(np.median([r["scale_median"] for r in rows])) if rows else None
        out[cap] = res
    if median_scaling:
        first = next(iter(caps))
        ratios = np.asarray([r[first]["scale_median"] for r in per_image if r[first]["n_images"]])
        out["scale_ratio"] = {"median": float(np.median(ratios)) if ratios.size else None,
                              "std": float(np.std(ratios)) if ratios.size else None, "cap": first}
    return out


def _per_image_csv(per_image: list, metas: list, caps: dict) -> str:
    lines = ["index,sequence,frame,cap," + ",".join(PER_IMAGE_FIELDS)]
    for i, (r, m) in enumerate(zip(per_image, metas)):
        for cap in caps:
            row = r[cap]
            vals = [row.get(k) for k in PER_IMAGE_FIELDS[:-1]] + [row.get("scale_median")]
            cells = ["" if not row["n_images"] or v is None else repr(float(v)) for v in vals]
            lines.append(f"{i},{m['sequence']},{m['frame']},{cap}," + ",".join(cells))
    return "\n".join(lines) + "\n"


def _markdown(result: dict, title: str) -> str:
    text = metrics_markdown(result, title=title)
    notes = [f"- crop: {result['crop']}; median scaling: {'on' if result['median_scaling'] else 'off'}; "
             f"network input {result['network_size'][1]}x{result['network_size'][0]}; "
             f"predicted inverse depth resized bilinearly to the gt size"]
    sr = result.get("scale_ratio")
    if sr and sr.get("median") is not None:
        notes.append(f"- scale ratio median(gt)/median(pred) on {sr['cap']}: median {sr['median']:.4f}, "
                     f"std {sr['std']:.4f}")
    return text + "\n" + "\n".join(notes) + "\n"


def _grid_indices(n: int, k: int) -> list[int]:
    if n == 0 or k <= 0:
        return []
    return sorted({int(round(v)) for v in np.linspace(0, n - 1, min(k, n))})


@torch.no_grad()
def evaluate_depth_checkpoint(ckpt, data_root=None, dataset=None, split_file=None, out_dir=None, device="cpu",
                              overrides=None, median_scaling=None, batch_size: int = 4, crop=None,
                              num_workers=None, save_predictions: bool = False, progress: bool = True,
                              overwrite: bool = False) -> dict:
    """Evaluate the depth net of checkpoint ``ckpt`` on the test split; see the module docstring.

    ``dataset``/``data_root``/``split_file`` replace ``data.dataset``/``data.root``/
    ``data.split`` (a ``data_root`` without ``dataset``: the layout on disk decides, see
    :func:`resolve_for_eval`); ``crop``: ``"garg"`` | ``"none"`` | None (dataset default);
    ``median_scaling``: None = ``eval.median_scaling``; ``num_workers``: None =
    ``data.num_workers``. ``out_dir`` appears complete or not at all
    (:func:`featrecon.io.staged_dir`: an existing folder is replaced when it holds an earlier
    eval-depth's outputs, else refused unless ``overwrite``). Returns ``{cap: {abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3,
    n_images, n_skipped[, scale_median]}, ["scale_ratio": {median, std, cap}],
    "checkpoint", "dataset", "data_root", "split", "crop", "median_scaling", "n_images",
    "network_size": [h, w][, "files": [...]]}``.
    """
    if out_dir is not None:
        check_output_dir(out_dir, overwrite, OWNER)
    cfg, depth_net, _, explicit = load_for_eval(ckpt, device, overrides, dataset, data_root, split_file)
    plugins = resolve_for_eval(cfg, explicit, "eval-depth", needs=("triplet", "test", "depth_gt"))
    crop = default_crop(cfg, explicit, plugins) if crop is None else crop
    if crop not in ("garg", "none"):
        raise ConfigError(f"crop: expected 'garg' or 'none', got {crop!r}")
    median_scaling = cfg.eval.median_scaling if median_scaling is None else bool(median_scaling)
    caps = _caps(cfg)
    ds = build_dataset(cfg, "test", plugins=plugins)
    if len(ds) == 0:
        raise DataError(f"{cfg.data.root or cfg.data.dataset}: the test split has no frames")
    workers = cfg.data.num_workers if num_workers is None else int(num_workers)
    grid_at = set(_grid_indices(len(ds), cfg.eval.grid_frames)) if out_dir is not None else set()
    per_image, metas, grid, saved = _score_frames(cfg, ds, depth_net, caps, crop, median_scaling, device,
                                                  int(batch_size), workers, grid_at, save_predictions, progress)
    result = _aggregate(per_image, caps, median_scaling)
    result.update({"checkpoint": str(ckpt), "dataset": cfg.data.dataset, "data_root": cfg.data.root,
                   "split": cfg.data.split, "crop": crop, "median_scaling": median_scaling,
                   "n_images": len(per_image), "network_size": [cfg.data.height, cfg.data.width]})
    if out_dir is not None:
        with staged_dir(out_dir, overwrite, OWNER) as stage:
            result["files"] = _write_outputs(stage, Path(out_dir), result, per_image, metas, caps, grid, saved)
    return result


def _score_frames(cfg, ds, depth_net, caps, crop, median_scaling, device, batch_size, workers, grid_at,
                  save_predictions, progress):
    """The depth net on every test frame, each scored at its ground truth's size: ``(per-image
    results, metas, grid tiles, saved predictions)``."""
    loader = SignalSafeDataLoader(ds, batch_size=batch_size, shuffle=False, num_workers=workers, collate_fn=_collate)
    grid, per_image, metas, saved = [], [], [], []
    dev = torch.device(device)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(ds), desc="eval-depth", unit="img", file=sys.stderr, dynamic_ncols=True)
    for batch in loader:
        if any(g is None for g in batch["depth_gt"]):
            m = batch["meta"][0]
            raise DataError(f"{cfg.data.root or cfg.data.dataset}: test frame {m['sequence']} {m['frame']} has no "
                            "ground-truth depth (KITTI raw: velodyne_points; odometry layout: depth_2/)")
        depth = depth_net(batch["ref"].to(dev))["depth"].float()  # (B, 1, h, w) metres
        preds = depth_to_gt_size(depth, batch["depth_gt"])
        for j, (pred, gt, meta) in enumerate(zip(preds, batch["depth_gt"], batch["meta"])):
            i = len(per_image)
            g = gt[0].double().numpy()
            per_image.append(evaluate_depth([g], [pred], caps, crop=None if crop == "none" else crop,
                                            median_scaling=median_scaling))
            metas.append(meta)
            if save_predictions:
                saved.append(depth[j, 0].cpu().numpy())
            if i in grid_at:
                grid.append((batch["ref"][j].permute(1, 2, 0).numpy(), depth[j, 0].cpu().numpy(), g))
        if bar is not None:
            bar.update(len(preds))
    if bar is not None:
        bar.close()
    return per_image, metas, grid, saved


def _write_outputs(out: Path, final: Path, result: dict, per_image, metas, caps, grid, saved) -> list[str]:
    """Write into ``out``; the paths recorded (``files``) are those of ``final``, where ``out`` goes."""
    files = {name: out / name for name in ("metrics.json", "metrics.md", "per_image.csv")}
    if saved:
        files["predictions.npz"] = out / "predictions.npz"
        buf = io.BytesIO()
        np.savez_compressed(buf, depth=np.stack(saved).astype(np.float32),
                            sequence=np.asarray([m["sequence"] for m in metas]),
                            frame=np.asarray([int(m["frame"]) for m in metas], dtype=np.int64))
        atomic_write_bytes(files["predictions.npz"], buf.getvalue())
    title = f"Depth: {result['checkpoint']} on {result['dataset']} test ({result['n_images']} images)"
    atomic_write_text(files["metrics.md"], _markdown(result, title))
    atomic_write_text(files["per_image.csv"], _per_image_csv(per_image, metas, caps))
    paths = [str(final / p.name) for p in files.values()]
    atomic_write_text(files["metrics.json"], to_json({**result, "files": paths}))
    if grid:  # results first: a picture that cannot be drawn costs nothing else
        imgs, preds, gts = zip(*grid)
        try:
            plots.plot_depth_grid(list(imgs), list(preds), list(gts), out / "depth_grid.png")
        except (FeatreconError, ImportError, OSError) as exc:
            print(f"note: picture skipped (results written): depth_grid.png ({' '.join(str(exc).split())})",
                  file=sys.stderr)
        else:
            paths.append(str(final / "depth_grid.png"))
            atomic_write_text(files["metrics.json"], to_json({**result, "files": paths}))
    return paths
