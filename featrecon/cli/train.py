"""``featrecon train``: train depth + VO with the stereo, temporal and feature losses.

Data: ``data.dataset`` names any registered dataset of the triplet schema (built-in or a
plugin's, :mod:`featrecon.data.capabilities`). A data root given (``--data-root DIR`` or
``data.root``) is used or refused, never ignored: without an explicit ``data.dataset`` the
layout found in DIR picks the dataset (:func:`featrecon.data.detect.resolve_dataset`); an
explicit one must look like DIR; ``synthetic`` (rendered into ``data.cache_dir``) refuses
a root. ``dataset: synthetic`` in a config file (configs/base.yaml, under every shipped
row) is the default, not a choice: only ``--set data.dataset=...`` or a config file
naming another dataset count as explicit.
"""
from __future__ import annotations

import json
import os
import sys

from featrecon.config import PACKAGED_CONFIGS, DataConfig, flag_updates, load_config, parse_override
from featrecon.data.capabilities import require
from featrecon.data.detect import resolve_dataset
from featrecon.plugins import plugin_context

NAME = "train"
HELP = "train the depth and VO networks (Baseline / Temporal / + any feature loss)"
EXAMPLE = "featrecon train --config configs/rows/baseline.yaml --out runs/baseline --set train.steps=200"
DEFAULT_CONFIG = PACKAGED_CONFIGS / "rows" / "temporal.yaml"  # the Temporal row, shipped with the package


def add_arguments(p):
    p.add_argument("--config", default=None,
                   help="YAML config or packaged name, e.g. baseline (default: temporal, configs/rows/temporal.yaml)")
    p.add_argument("--feature", default=None, help="feature plugin for the feature reconstruction loss")
    p.add_argument("--data-root", default=None,
                   help="dataset root; without --set data.dataset=NAME the layout found there picks the dataset "
                        "(default: no root: the synthetic renderer's cache)")
    p.add_argument("--out", default="runs/train", help="run directory (default: runs/train)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its latest checkpoint")
    p.add_argument("--deterministic", action="store_true", help="bit-identical runs on CPU for the same seed")
    p.add_argument("--device", default=None, help="cpu | cuda | cuda:N (sets train.device)")


def dataset_choice(cfg, overrides) -> tuple[bool, bool]:
    """``(dataset_explicit, root_explicit)`` of a resolved train config.

    The dataset is explicit when ``--set data.dataset=`` names it, or a config file names
    one other than the built-in default (``synthetic``); the root when a config file,
    ``--data-root`` or ``--set`` gave a non-empty ``data.root``.
    """
    explicit = getattr(cfg, "explicit_keys", set())
    cli = {parse_override(text)[0] for text in overrides or []}
    dataset_explicit = "data.dataset" in cli or (
        "data.dataset" in explicit and cfg.data.dataset != DataConfig().dataset)
    root_explicit = "data.root" in explicit and bool(str(cfg.data.root).strip())
    return dataset_explicit, root_explicit


def resolve_data(cfg, overrides, plugins=None, quiet: bool = False) -> str | None:
    """Check or choose ``cfg.data.dataset`` for its data root, then require a trainable dataset.

    Returns the dataset name when the data root's layout chose it (a note goes to stderr).
    """
    if plugins is None:
        plugins = plugin_context()
    dataset_explicit, root_explicit = dataset_choice(cfg, overrides)
    chosen = resolve_dataset(plugins.datasets, cfg.data, dataset_explicit, root_explicit)
    if chosen and not quiet and os.environ.get("RANK", "0") == "0":  # one note under torchrun
        print(f"train: {cfg.data.root} has the {chosen} layout: data.dataset={chosen}", file=sys.stderr)
    for what in ("triplet", "train"):
        require(plugins.datasets, cfg.data.dataset, what, "train")
    return chosen


def config_from_args(args):
    """The resolved config of a train invocation (file <- CLI flags <- --set), its dataset checked."""
    path = args.config or (DEFAULT_CONFIG if DEFAULT_CONFIG.exists() else None)
    updates = flag_updates({"feature.name": args.feature, "data.root": args.data_root,
                            "train.deterministic": args.deterministic, "train.device": args.device})
    cfg = load_config(path, args.overrides, updates=updates)
    resolve_data(cfg, args.overrides)
    return cfg


def startup_line(cfg, args) -> str:
    """One line: what this run trains, on what, at which size, into which folder."""
    row = args.config or (str(DEFAULT_CONFIG) if DEFAULT_CONFIG.exists() else "built-in defaults")
    terms = " + ".join(f"{w:g} {n}" for n, w in cfg.loss.terms.items() if w and (n != "fr" or cfg.feature.name))
    data = cfg.data.root or "the rendered cache"
    return (f"train: {row}; feature {cfg.feature.name or 'none'}; dataset {cfg.data.dataset} ({data}); "
            f"{cfg.data.width}x{cfg.data.height}, batch {cfg.train.batch_size}, {cfg.train.steps} steps; "
            f"loss {terms} (sums over pixels, so its scale grows with the image size) -> {args.out}")


def run(args) -> int:
    # lazy: keeps featrecon --help free of torch (torch, the trainer)
    from featrecon.training.trainer import Trainer

    cfg = config_from_args(args)
    trainer = Trainer(cfg, args.out, resume=args.resume)
    if trainer.is_main:
        print(startup_line(cfg, args), file=sys.stderr)
    summary = trainer.run()
    if trainer.is_main:
        print(json.dumps({k: summary[k] for k in ("step", "finished", "bad_steps", "checkpoint")}))
    if summary["interrupted_by"]:
        return 128 + int(summary["interrupted_by"])
    return 0
