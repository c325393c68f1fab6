"""``featrecon train``: train depth + VO with the stereo, temporal and feature losses."""
from __future__ import annotations

import json
from pathlib import Path

from featrecon.config import load_config

NAME = "train"
HELP = "train the depth and VO networks (Baseline / Temporal / + any feature loss)"
DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "rows" / "temporal.yaml"


def add_arguments(p):
    p.add_argument("--config", default=None,
                   help="YAML config (default: configs/rows/temporal.yaml when present, else built-in defaults)")
    p.add_argument("--feature", default=None, help="feature plugin for the feature reconstruction loss")
    p.add_argument("--data-root", default=None, help="dataset root (default: the synthetic renderer's cache)")
    p.add_argument("--out", default="runs/train", help="run directory (default: runs/train)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its latest checkpoint")
    p.add_argument("--deterministic", action="store_true", help="bit-identical runs on CPU for the same seed")
    p.add_argument("--device", default=None, help="cpu | cuda | cuda:N (sets train.device)")


def config_from_args(args):
    """The resolved config of a train invocation (file <- CLI flags <- --set)."""
    path = args.config or (DEFAULT_CONFIG if DEFAULT_CONFIG.exists() else None)
    updates: dict = {}
    if args.feature:
        updates.setdefault("feature", {})["name"] = args.feature
    if args.data_root:
        updates.setdefault("data", {})["root"] = args.data_root
    if args.deterministic:
        updates.setdefault("train", {})["deterministic"] = True
    if args.device:
        updates.setdefault("train", {})["device"] = args.device
    return load_config(path, args.overrides, updates=updates)


def run(args) -> int:
    from featrecon.training.trainer import Trainer

    cfg = config_from_args(args)
    trainer = Trainer(cfg, args.out, resume=args.resume)
    summary = trainer.run()
    if trainer.is_main:
        print(json.dumps({k: summary[k] for k in ("step", "finished", "bad_steps", "checkpoint")}))
    if summary["interrupted_by"]:
        return 128 + int(summary["interrupted_by"])
    return 0
