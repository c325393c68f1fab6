"""The command ``featrecon train-featdepth``: train the FeatDepth auto-encoder on the training images.

Registered through the ``featrecon_register_commands`` hook (:mod:`featrecon_plugins.featdepth`).

``featrecon train-featdepth --out RUN_DIR [--config CFG] [--data-root DIR] [--resume] [--device D]
[--set featdepth.steps=N ...]``. The images are those ``featrecon train`` would use with the same
config: the training split of ``data.dataset`` at ``data.width x data.height`` (a data root picks
or checks the dataset the same way). The checkpoint ``RUN_DIR/latest.pt`` is what
``--feature featdepth --set feature.weights=RUN_DIR/latest.pt`` loads; ``RUN_DIR/panel.png``
shows an image, its reconstruction and the feature.
"""
from __future__ import annotations

import json
import sys

from featrecon.config import flag_updates, load_config

NAME = "train-featdepth"
HELP = "train the FeatDepth auto-encoder feature (reconstruction + discriminative + convergent losses)"
SET_HELP = "override a config value, e.g. --set featdepth.steps=500 or --set data.width=256 (repeatable)"
EXAMPLE = ("featrecon train-featdepth --config baseline --out runs/featdepth --set featdepth.steps=500; "
           "featrecon train --feature featdepth --set feature.weights=runs/featdepth/latest.pt")


def add_arguments(p) -> None:
    p.add_argument("--config", metavar="CFG", help="YAML config or packaged name whose data: section is used")
    p.add_argument("--data-root", metavar="DIR",
                   help="dataset root (sets data.root; without --set data.dataset=NAME its layout picks the dataset; "
                        "default: the synthetic renderer's cache)")
    p.add_argument("--out", default="runs/featdepth", metavar="RUN_DIR", help="run directory (default runs/featdepth)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its latest checkpoint")
    p.add_argument("--device", help="cpu | cuda | cuda:N (sets train.device)")


def config_from_args(args):
    """Config file <- CLI flags <- --set, the dataset checked against the data root as for train."""
    # lazy: keeps featrecon --help free of torch (the hook imports this module)
    from featrecon.cli.train import dataset_choice
    from featrecon.data.capabilities import require
    from featrecon.data.detect import resolve_dataset
    from featrecon.plugins import plugin_context

    updates = flag_updates({"data.root": args.data_root, "train.device": args.device})
    cfg = load_config(args.config, args.overrides, updates=updates)
    plugins = plugin_context()
    chosen = resolve_dataset(plugins.datasets, cfg.data, *dataset_choice(cfg, args.overrides))
    if chosen:
        print(f"{NAME}: {cfg.data.root} has the {chosen} layout: data.dataset={chosen}", file=sys.stderr)
    for what in ("triplet", "train"):
        require(plugins.datasets, cfg.data.dataset, what, NAME)
    return cfg


def run(args) -> int:
    # lazy: keeps featrecon --help free of torch (the hook imports this module; the trainer: torch)
    from featrecon_plugins.featdepth.trainer import FeatDepthTrainer

    cfg = config_from_args(args)
    summary = FeatDepthTrainer(cfg, args.out, resume=args.resume).run()
    print(json.dumps({"step": summary["step"], "finished": summary["finished"], "checkpoint": summary["checkpoint"],
                      "rec": summary["metrics"].get("rec")}))
    if summary["interrupted_by"]:
        return 128 + int(summary["interrupted_by"])
    return 0
