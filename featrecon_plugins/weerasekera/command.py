"""The command ``featrecon train-descriptor``: train the Weerasekera-style descriptor from posed RGB-D pairs.

Registered through the ``featrecon_register_commands`` hook (:mod:`featrecon_plugins.weerasekera`).

``featrecon train-descriptor --data-root DIR [--format posed_rgbd|tum|kitti_pseudo] --out RUN_DIR
[--config CFG] [--resume] [--val-root DIR] [--cost l1|cosine] [--device D] [--set descriptor.steps=N ...]``.
``kitti_pseudo`` is the folder written by ``featrecon export-pseudo-gt`` (posed RGB-D layout). The loss and
the run directory are described in :mod:`featrecon_plugins.weerasekera.trainer`; the checkpoint ``RUN_DIR/latest.pt``
is what ``--feature weerasekera* --set feature.weights=RUN_DIR/latest.pt`` loads.
"""
from __future__ import annotations

import json

from featrecon.config import flag_updates, load_config

NAME = "train-descriptor"
HELP = "train the dense descriptor with an epipolar matching cost-volume loss (ground truth or pseudo GT)"


EXAMPLE = ("featrecon train-descriptor --config configs/descriptor/ground_truth.yaml "
           "--data-root data/synth_posed --out runs/desc_gt --set descriptor.steps=500")
def add_arguments(p) -> None:
    p.add_argument("--data-root", metavar="DIR", help="training pairs (sets data.root)")
    p.add_argument("--format", choices=("posed_rgbd", "tum", "kitti_pseudo"),
                   help="data layout (sets descriptor.format; default: the config's, posed_rgbd)")
    p.add_argument("--out", default="runs/descriptor", metavar="RUN_DIR",
                   help="run directory (default runs/descriptor)")
    p.add_argument("--config", metavar="CFG", help="YAML config (e.g. configs/descriptor/ground_truth.yaml)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its latest checkpoint")
    p.add_argument("--val-root", metavar="DIR",
                   help="held-out pairs for the matching accuracy (default: the last scene when there are >= 2)")
    p.add_argument("--cost", choices=("l1", "cosine"), default="l1", help="matching cost (default l1)")
    p.add_argument("--device", help="cpu | cuda | cuda:N (sets train.device)")


def config_from_args(args):
    """Config file <- CLI flags <- --set."""
    updates = flag_updates({"data.root": args.data_root, "descriptor.format": args.format,
                            "train.device": args.device})
    return load_config(args.config, args.overrides, updates=updates)


def run(args) -> int:
    # lazy: keeps featrecon --help free of torch (the hook imports this module; the trainer: torch)
    from featrecon_plugins.weerasekera.trainer import DescriptorTrainer

    cfg = config_from_args(args)
    trainer = DescriptorTrainer(cfg, args.out, resume=args.resume, cost=args.cost, val_root=args.val_root)
    summary = trainer.run()
    val = summary["metrics"].get("val", {})
    print(json.dumps({"step": summary["step"], "finished": summary["finished"], "checkpoint": summary["checkpoint"],
                      "val_acc": val.get("acc")}))
    if summary["interrupted_by"]:
        return 128 + int(summary["interrupted_by"])
    return 0
