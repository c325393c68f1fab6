"""``featrecon match``: stereo matching analysis of dense features (the paper's matching figure).

One pair::

    featrecon match --left L.png --right R.png [--disparity GT.npy|GT.pfm|GT.png |
        --depth DEPTH.png --calib calib.txt] --features rgb,kitti=NAME
        [--weights kitti=CKPT] [--set LABEL.KEY=VALUE] [--max-disp 64] [--pixels "u,v;u,v"] --out DIR

Held-out pairs of a rendered synthetic dataset (``featrecon synth``; any KITTI odometry
layout with ``depth_2`` ground truth)::

    featrecon match --data-root DIR [--sequence NN[,MM]] [--frames 8] --features ... --out DIR

``--features`` items are ``NAME`` or ``LABEL=NAME`` (the same feature may appear twice under
two labels, e.g. ``trained=NAME,fresh=NAME``). ``--weights LABEL=VALUE`` sets a feature's
``weights`` option (``--set LABEL.weights=VALUE``); what VALUE means is the feature's own
business (its factory gets the options as given and no depth net): a weights file, a
``featrecon train`` checkpoint for a feature computed by the depth net, or a word such as
``untrained[:SEED]`` for a freshly initialised network (see ``featrecon plugins``).

Ground truth: disparity files (.npy, .pfm, KITTI 16-bit .png = disparity x 256; 0 / inf =
invalid) or a depth PNG (metres x 256) with a KITTI odometry ``calib.txt`` (P2, P3) or raw
``calib_cam_to_cam.txt`` (P_rect_02/03): ``d = fx b / Z``, ``b = (P2[0,3] - P3[0,3]) / fx``.
Scored pixels: gt valid, ``d <= max_disp - 1``, match inside the right image and, in
dataset mode with ``depth_3``, visible in the right view (left-right consistent gt).

Writes ``matching.md``, ``matching.json``, ``cost_curves.png`` (one panel per pixel, one line
per feature, gt dashed) and ``disparity_maps.png`` (WTA maps next to the gt) to ``--out``.
Dataset mode averages the table over the pairs and plots the first pair.
"""
from __future__ import annotations

import contextlib
import itertools
import json
import math
import sys
from pathlib import Path

import numpy as np

from featrecon.commands import positive_int
from featrecon.errors import ConfigError, DataError, PluginError
from featrecon.io import atomic_write_text, check_output_dir, staged_dir
from featrecon.plugins import plugin_context

NAME = "match"
HELP = "stereo matching analysis: cost curves and winner-take-all disparity quality of dense features"


EXAMPLE = "featrecon match --data-root runs/synth --features rgb --out runs/match"
def add_arguments(p) -> None:
    p.add_argument("--left", metavar="L.png", help="left (reference) image of a rectified pair")
    p.add_argument("--right", metavar="R.png", help="right image")
    p.add_argument("--disparity", metavar="GT", help="left ground-truth disparity: .npy, .pfm or KITTI .png")
    p.add_argument("--depth", metavar="DEPTH.png", help="left ground-truth depth PNG (metres x 256); needs --calib")
    p.add_argument("--calib", metavar="FILE", help="KITTI calib.txt (P2, P3) or calib_cam_to_cam.txt")
    p.add_argument("--data-root", metavar="DIR", help="KITTI-odometry-layout dataset with depth_2 (dataset mode)")
    p.add_argument("--sequence", metavar="NN", help="dataset mode: sequence(s), comma separated (default: the last, "
                                                   "held out by the synthetic split)")
    p.add_argument("--frames", type=positive_int, default=8, metavar="N", help="dataset mode: evenly spaced pairs (default 8)")
    p.add_argument("--features", required=True, metavar="LIST", help="comma list of NAME or LABEL=NAME")
    p.add_argument("--weights", action="append", default=[], metavar="LABEL=PATH",
                   help="weights option of a feature (repeatable), passed to the feature as given "
                        "(e.g. a file, or untrained[:SEED] where the feature offers a fresh network)")
    p.add_argument("--max-disp", type=positive_int, default=64, metavar="D", help="disparities searched: 0..D-1 (default 64)")
    p.add_argument("--pixels", metavar="U,V;U,V", help="pixels for the cost curves (default: 4 well spread)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an --out folder that holds other files (its earlier outputs are replaced anyway)")
    p.add_argument("--device", default="cpu", help="cpu | cuda | cuda:N (default cpu)")


# ------------------------------------------------------------------ features

def parse_features(text: str) -> list[tuple[str, str]]:
    """``"rgb,fresh=NAME"`` -> [(label, name)]; labels must be unique."""
    specs = []
    for item in (s.strip() for s in str(text).split(",")):
        if not item:
            continue
        label, _, name = item.partition("=") if "=" in item else (item, "", item)
        label, name = label.strip(), name.strip()
        if not label or not name:
            raise ConfigError(f"--features {text}: item {item!r} must be NAME or LABEL=NAME")
        if label in (s[0] for s in specs):
            raise ConfigError(f"--features {text}: label {label!r} appears twice (use LABEL=NAME to tell them apart)")
        specs.append((label, name))
    if not specs:
        raise ConfigError("--features: give at least one feature, e.g. --features rgb")
    return specs


def feature_options(specs, weights: list[str], overrides: list[str]) -> dict:
    """{label: options} from ``--weights LABEL=PATH`` and ``--set LABEL.KEY=VALUE``."""
    labels = [s[0] for s in specs]
    opts: dict = {label: {} for label in labels}
    for flag, items in (("--weights", weights), ("--set", overrides)):
        for text in items:
            key, sep, value = text.partition("=")
            label, dot, opt = (key, ".", "weights") if flag == "--weights" else key.partition(".")
            if not sep or not dot or not opt or label.strip() not in opts:
                form = "LABEL=PATH" if flag == "--weights" else "LABEL.KEY=VALUE"
                raise ConfigError(f"{flag} {text}: expected {form} with LABEL one of {', '.join(labels)}")
            opts[label.strip()][opt.strip()] = value.strip()
    return opts


def build_extractors(specs, options: dict, device: str) -> dict:
    """{label: FeatureExtractor} in eval mode on ``device``; one-line PluginError per bad feature.

    Each factory gets its options as given and a context without a depth net.
    """
    # lazy: keeps featrecon --help free of torch (torch, cv2)
    from featrecon.features import FeatureContext, build_feature

    registry = plugin_context().features
    for label, name in specs:
        try:
            registry.get(name)
        except PluginError as exc:
            raise PluginError(f"--features {label}={name}: {exc}" if label != name else f"--features: {exc}") from None
    out = {}
    for label, name in specs:
        opts = dict(options[label])
        context = FeatureContext(device=device)
        weights = str(opts.get("weights", ""))
        try:
            fx = build_feature(registry, name, opts, context)
        except PluginError as exc:
            hint = f" (pass --weights {label}=PATH)" if not weights else ""
            raise PluginError(f"--features {label}: {exc}{hint}") from None
        out[label] = fx.to(device).eval()
    return out


# ------------------------------------------------------------------ inputs

def _rgb(path, what: str) -> np.ndarray:
    # lazy: keeps featrecon --help free of torch (torch, cv2)
    from featrecon.data.image_io import read_rgb

    if not path:
        raise ConfigError(f"--{what}: required (give --left and --right, or --data-root)")
    return read_rgb(path)


def _check_size(arr, ref, path, what: str) -> None:
    if arr.shape[:2] != ref.shape[:2]:
        raise DataError(f"{path}: {what} is {arr.shape[1]}x{arr.shape[0]}, the left image is "
                        f"{ref.shape[1]}x{ref.shape[0]}")


def load_pair(args) -> dict:
    """Pair mode inputs: {"left", "right", "gt" (or None), "valid" (or None), "name"}."""
    # lazy: keeps featrecon --help free of torch (torch, cv2)
    from featrecon.data.image_io import read_depth_png
    from featrecon.data.disparity_files import read_disparity, stereo_from_calib
    from featrecon.evaluation.matching import gt_disparity_from_depth

    left, right = _rgb(args.left, "left"), _rgb(args.right, "right")
    _check_size(right, left, args.right, "right image")
    gt = None
    if args.disparity and args.depth:
        raise ConfigError("--disparity and --depth: give one ground truth, not both")
    if args.disparity:
        gt = read_disparity(args.disparity)
        _check_size(gt, left, args.disparity, "disparity")
    elif args.depth:
        if not args.calib:
            raise ConfigError(f"--depth {args.depth}: needs --calib (KITTI calib.txt or calib_cam_to_cam.txt)")
        depth = read_depth_png(args.depth)
        _check_size(depth, left, args.depth, "depth map")
        gt = gt_disparity_from_depth(depth, *stereo_from_calib(args.calib, left.shape[1]))
    elif args.calib:
        raise ConfigError(f"--calib {args.calib}: only used with --depth")
    return {"left": left, "right": right, "gt": gt, "valid": None, "name": f"{args.left} | {args.right}"}


def dataset_frames(root, sequences: str | None, frames: int) -> list[tuple[Path, str, float, float]]:
    """(sequence folder, frame id, fx, baseline, cx_L - cx_R) of ``frames`` evenly spaced frames per sequence.

    ``sequences``: comma list, default the last sequence (held out by the synthetic split).
    """
    # lazy: keeps featrecon --help free of torch (torch, cv2)
    from featrecon.data.kitti.odometry import find_sequences
    from featrecon.data.disparity_files import stereo_from_calib

    if frames < 1:
        raise ConfigError(f"--frames: must be >= 1, got {frames}")
    root = Path(root)
    found = find_sequences(root)
    names = [s.strip() for s in sequences.split(",") if s.strip()] if sequences else found[-1:]
    items = []
    for s in names:
        d = root / "sequences" / s
        if s not in found:
            raise DataError(f"{d}: sequence not found (found: {', '.join(found) or 'none'})")
        fx, b, offset = stereo_from_calib(d / "calib.txt")
        ids = sorted(p.stem for p in (d / "image_2").glob("*.png"))
        picks = sorted(set(np.linspace(0, len(ids) - 1, min(frames, len(ids))).round().astype(int))) if ids else []
        items += [(d, ids[i], fx, b, offset) for i in picks]
    if not items:
        raise DataError(f"{root}: no stereo pairs found in sequence(s) {', '.join(names) or 'none'}")
    return items


def load_dataset_pair(d: Path, f: str, fx: float, b: float, offset: float = 0.0) -> dict:
    """One dataset pair (as :func:`load_pair`) plus "visible" (right-view visibility from depth_3, or None)."""
    # lazy: keeps featrecon --help free of torch (torch, cv2)
    from featrecon.data.image_io import read_depth_png, read_rgb
    from featrecon.evaluation.matching import gt_disparity_from_depth, occlusion_mask

    left, right = read_rgb(d / "image_2" / f"{f}.png"), read_rgb(d / "image_3" / f"{f}.png")
    _check_size(right, left, d / "image_3" / f"{f}.png", "right image")
    dpath = d / "depth_2" / f"{f}.png"
    if not dpath.is_file():
        raise DataError(f"{dpath}: no depth_2 ground truth (dataset mode needs a rendered synthetic dataset "
                        "or depth_2 maps)")
    depth = read_depth_png(dpath)
    _check_size(depth, left, dpath, "depth map")
    gt = gt_disparity_from_depth(depth, fx, b, offset)
    visible, rpath = None, d / "depth_3" / f"{f}.png"
    if rpath.is_file():
        right_depth = read_depth_png(rpath)
        _check_size(right_depth, left, rpath, "depth map")
        visible = occlusion_mask(gt, gt_disparity_from_depth(right_depth, fx, b, offset))
    return {"left": left, "right": right, "gt": gt, "visible": visible, "name": f"{d.name}/{f}"}


def _pixels(text: str | None):
    if not text:
        return None
    try:
        pts = [tuple(int(x) for x in item.split(",")) for item in text.split(";") if item.strip()]
    except ValueError:
        pts = [()]
    if not pts or any(len(p) != 2 for p in pts):
        raise ConfigError(f"--pixels {text}: expected 'u,v;u,v' (integer column,row pairs)")
    return pts


# ------------------------------------------------------------------ reports

def _clean(x):
    """NaN -> None for strict JSON."""
    return None if isinstance(x, float) and math.isnan(x) else x


def markdown(table: dict, specs, header: str) -> str:
    """One row per feature: EPE, within 1 px, within 3 px."""
    lines = ["# Stereo matching: winner-take-all disparity quality\n", header, "",
             "| feature | EPE [px] | within 1 px [%] | within 3 px [%] |", "|---|---|---|---|"]
    fmt = (lambda v, p: "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{p}f}")
    for label, name in specs:
        q = table[label]
        shown = label if label == name else f"{label} ({name})"
        lines.append(f"| {shown} | {fmt(q['epe'], 3)} | {fmt(q['within_1px'], 2)} | {fmt(q['within_3px'], 2)} |")
    return "\n".join(lines) + "\n"


def _match_pairs(pairs, extractors, specs, args, pixels, total: int | None):
    """Match every pair with every extractor: ``(per-pair scores, (first pair, its pixels, its result,
    its valid mask))``; the first pair's pixels are reused for the others when ``--pixels`` is unset."""
    # lazy: keeps featrecon --help free of torch (torch, cv2)
    from featrecon.evaluation.matching import match_features, matchable_mask

    per_pair, first = [], None
    progress = contextlib.nullcontext()
    if total is not None:
        from tqdm import tqdm
        progress = tqdm(desc="match", unit="pair", total=total, mininterval=1.0, file=sys.stderr)
    with progress as bar:
        for pair in pairs:
            valid = None
            if pair["gt"] is not None:
                valid = matchable_mask(pair["gt"], args.max_disp)
                if pair.get("visible") is not None:
                    valid &= pair["visible"]
            try:
                res = match_features(pair["left"], pair["right"], extractors, args.max_disp, gt_disp=pair["gt"],
                                     pixels=pixels if first is None else (pixels or first[1]), valid=valid,
                                     device=args.device)
            except ValueError as exc:
                raise DataError(f"{pair['name']}: {exc}" if "pixel" not in str(exc) else f"--pixels: {exc}") \
                    from None
            if first is None:
                first = (pair, res[specs[0][0]]["pixels"], res, valid)
            per_pair.append({"pair": pair["name"], "n_valid": int(valid.sum()) if valid is not None else 0,
                             "quality": {k: r["quality"] for k, r in res.items()}})
            if bar is not None:
                bar.update(1)
    return per_pair, first


def run(args) -> int:
    # lazy: keeps featrecon --help free of torch (torch, cv2)
    from featrecon.evaluation.matching import QUALITY_KEYS
    from featrecon.evaluation.plots import plot_cost_curves, plot_disparity_maps

    dataset = bool(args.data_root)
    if dataset and (args.left or args.right or args.disparity or args.depth or args.calib):
        raise ConfigError("--data-root: dataset mode takes no --left/--right/--disparity/--depth/--calib")
    specs = parse_features(args.features)
    options = feature_options(specs, args.weights, args.overrides)
    pixels = _pixels(args.pixels)
    out = Path(args.out)
    items = dataset_frames(args.data_root, args.sequence, args.frames) if dataset else [None]
    pairs = (load_dataset_pair(*it) if dataset else load_pair(args) for it in items)
    first_pair = next(pairs)  # input errors before any feature is built
    check_output_dir(out, args.overwrite, NAME)  # then the output folder, before any work
    pairs = itertools.chain([first_pair], pairs)
    extractors = build_extractors(specs, options, args.device)
    per_pair, (pair, pts, res, valid) = _match_pairs(pairs, extractors, specs, args, pixels,
                                                     len(items) if dataset else None)
    has_gt = pair["gt"] is not None
    table = {}
    for label, _ in specs:
        qs = [p["quality"][label] for p in per_pair if p["quality"][label] is not None]
        table[label] = {k: float(np.nanmean([q[k] for q in qs])) if qs and any(q["n"] for q in qs) else float("nan")
                        for k in QUALITY_KEYS}
    files = [out / "cost_curves.png", out / "disparity_maps.png"]
    what = f"{len(per_pair)} pairs of {args.data_root} (mean over pairs)" if dataset else f"pair {pair['name']}"
    scored = ("scored pixels: gt valid, d <= max_disp - 1, match inside the right image"
              + (", visible in the right view" if dataset and pair.get("visible") is not None else ""))
    header = (f"{what}; max disparity {args.max_disp - 1} px; {scored}; "
              f"{sum(p['n_valid'] for p in per_pair)} pixels in all.") if has_gt else \
        f"{what}: no ground truth given, so no scores (cost curves and WTA maps only)."
    text = markdown(table, specs, header) if has_gt else f"# Stereo matching\n\n{header}\n"
    result = {
        "mode": "dataset" if dataset else "pair", "max_disp": args.max_disp,
        "features": {label: {"name": name, **({k: _clean(v) for k, v in table[label].items()} if has_gt else {})}
                     for label, name in specs},
        "pixels": [list(p) for p in pts],
        "curves": {label: [[_clean(float(c)) if np.isfinite(c) else None for c in row] for row in r["curves"]]
                   for label, r in res.items()},
        "gt_at_pixels": [float(pair["gt"][v, u]) for u, v in pts] if has_gt else None,
        "per_pair": [{"pair": p["pair"], "n_valid": p["n_valid"],
                      "quality": {k: ({m: _clean(x) for m, x in q.items()} if q else None)
                                  for k, q in p["quality"].items()}} for p in per_pair],
        "files": [str(f) for f in files] + [str(out / "matching.md"), str(out / "matching.json")],
    }
    with staged_dir(out, args.overwrite, NAME) as stage:  # all the outputs, or none of them
        plot_cost_curves(res, stage / files[0].name, gt_disp=pair["gt"],
                         title=f"matching cost along the epipolar line: {pair['name']}")
        plot_disparity_maps(pair["left"], res, stage / files[1].name, gt_disp=pair["gt"], valid=valid,
                            max_disp=args.max_disp)
        atomic_write_text(stage / "matching.md", text)
        atomic_write_text(stage / "matching.json", json.dumps(result, indent=2) + "\n")
    print(text, end="")
    for f in result["files"]:
        print(f"wrote {f}")
    return 0
