"""``make demo``: the main job on the built-in synthetic data, end to end on the CPU.

1. for each of the config's ``prerequisites`` (configs/demo.yaml): render the ground truth it
   trains on (the training sequences' posed RGB-D twin, cached), then run its command through
   the command registry (:func:`featrecon.commands.run_command`) -- in the shipped config the
   descriptor training whose checkpoint the feature loss uses;
2. train the main job (configs/demo.yaml: Temporal + feature loss);
3. evaluate depth (both caps, no median scaling) and VO on the held-out sequences;
4. print the tables and the paths of the pictures.

``python -m featrecon.demo [--config FILE]``: ``configs/demo.yaml`` by default (``make demo``);
``configs/demo_quick.yaml`` (``make demo-quick``) trains the main job a third as long. Re-running
skips finished steps and resumes interrupted ones. Output: ``runs/<the config's file name>``
(``runs/demo``, ``runs/demo_quick``) or ``$FEATRECON_DEMO_OUT``; ``FEATRECON_DEMO_STEPS`` overrides
every training budget (``train.steps`` and each prerequisite's ``steps`` key; a smoke test).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from featrecon.commands import run_command
from featrecon.config import load_config, read_prerequisites, resolve_config_path, set_value
from featrecon.data.builtin import synthetic_root
from featrecon.errors import ConfigError, FeatreconError
from featrecon.evaluation.depth_eval import evaluate_depth_checkpoint
from featrecon.evaluation.depth_metrics import metrics_markdown
from featrecon.evaluation.vo_eval import evaluate_vo_checkpoint
from featrecon.evaluation.vo_report import vo_markdown
from featrecon.training.trainer import Trainer

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "demo.yaml"
_PREREQ_KEYS = ("command", "title", "data", "data_title", "out", "set", "args", "steps", "output", "into")


def _stage(title: str) -> None:
    print(f"\n=== {title}", flush=True)


def _finished(run: Path) -> bool:
    return (run / "summary.json").exists()


def prerequisites(path: Path = CONFIG) -> list[dict]:
    """The ``prerequisites:`` list of a config file (see configs/demo.yaml), checked; a file
    without one inherits its ``base:`` file's."""
    items = read_prerequisites(path) or []
    if not isinstance(items, list):
        raise ConfigError(f"{path}: prerequisites: expected a list of commands, got {items!r}")
    out = []
    for i, item in enumerate(items):
        where = f"{path}: prerequisites[{i}]"
        if not isinstance(item, dict) or not item.get("command"):
            raise ConfigError(f"{where}: expected a mapping with command: NAME, got {item!r}")
        unknown = sorted(set(item) - set(_PREREQ_KEYS))
        if unknown:
            raise ConfigError(f"{where}.{unknown[0]}: unknown key (keys: {', '.join(_PREREQ_KEYS)})")
        out.append({"title": f"{item['command']}", "data": "", "data_title": "ground truth ({n} training sequences)",
                    "out": str(item["command"]), "set": [], "args": [], "steps": "", "output": "latest.pt",
                    "into": "", **item})
    return out


def _render_ground_truth(cfg, layout: str) -> Path:
    """The training sequences of the synthetic config, rendered once (cached) in ``layout``.

    The main job's KITTI-layout render of all sequences comes first, so another layout of the
    same frames links its files instead of ray casting them a second time."""
    sc = cfg.data.synthetic
    synthetic_root(cfg.data)
    return synthetic_root(cfg.data, sequences=sc.sequences - sc.test_sequences, format=layout)


def _run_prerequisite(p: dict, config: Path, run: Path, data: Path | None, overrides: list[str]) -> int:
    """``featrecon COMMAND --config CONFIG ...`` for prerequisite ``p`` in ``run``; its exit status."""
    argv = ["--config", str(config), "--out", str(run)]
    if data is not None:
        argv += ["--data-root", str(data)]
    argv += [str(a) for a in p["args"]]
    for s in [*overrides, *p["set"]]:
        argv += ["--set", str(s)]
    if (run / p["output"]).exists():
        argv.append("--resume")
    return run_command(p["command"], argv)


def _print_results(depth: dict, vo: dict, run: Path, out: Path) -> None:
    """The demo's closing tables and the pictures to look at."""
    print("\nDepth (synthetic held-out sequences, no median scaling):")
    print(metrics_markdown(depth))
    rows = [(seq, r) for seq, r in vo["sequences"].items() if r.get("has_gt")]
    print("\nVisual odometry:")
    print(vo_markdown(rows) if rows else "(no ground-truth poses)")
    pictures = sorted((run / "panels").glob("*.png"))[-1:] + sorted((out / "eval_depth").glob("*.png")) + \
        sorted((out / "eval_vo").glob("*.png"))
    print("\nPictures:")
    for p in pictures:
        print(f"  {p}")


def _steps_from_env() -> int:
    text = os.environ["FEATRECON_DEMO_STEPS"]
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise ConfigError(f"FEATRECON_DEMO_STEPS: expected a positive whole number of steps, got {text!r}")
    return n


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m featrecon.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(CONFIG),
                        help="the demo's config (default configs/demo.yaml; configs/demo_quick.yaml trains a third as long)")
    args = parser.parse_args(argv)
    try:
        return _demo(args.config)
    except FeatreconError as exc:  # a bad config, data or checkpoint: one line, no traceback
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2


def _demo(config_arg: str) -> int:
    """:func:`main` after its arguments; its exit status."""
    config = resolve_config_path(config_arg)
    prereqs = prerequisites(config)
    overrides = []
    if os.environ.get("FEATRECON_DEMO_STEPS"):
        n = _steps_from_env()
        overrides += [f"train.steps={n}"] + [f"{p['steps']}={n}" for p in prereqs if p["steps"]]
    cfg = load_config(config, overrides)
    out = Path(os.environ.get("FEATRECON_DEMO_OUT") or Path("runs") / config.stem)
    t0 = time.time()
    sc = cfg.data.synthetic
    n_stages = sum(2 if p["data"] else 1 for p in prereqs) + 2
    stage = 0

    def next_stage(title: str) -> None:
        nonlocal stage
        stage += 1
        _stage(f"{stage}/{n_stages} {title}")

    for p in prereqs:
        data = None
        if p["data"]:
            next_stage(p["data_title"].format(cfg=cfg, n=sc.sequences - sc.test_sequences))
            data = _render_ground_truth(cfg, p["data"])
            print(f"posed RGB-D: {data}" if p["data"] == "posed_rgbd" else f"{p['data']}: {data}")
        next_stage(p["title"].format(cfg=cfg))
        run = out / p["out"]
        if not _finished(run):
            rc = _run_prerequisite(p, config, run, data, overrides)
            if rc != 0:
                print(f"featrecon {p['command']} stopped (status {rc}); run the demo again to resume it",
                      file=sys.stderr)
                return rc
        else:
            print(f"done already: {run}")
        if p["into"]:
            set_value(cfg, p["into"], str(run / p["output"]))

    next_stage(f"Temporal + feature loss '{cfg.feature.name}' ({cfg.train.steps} steps, "
               f"{cfg.data.width}x{cfg.data.height}, batch {cfg.train.batch_size})")
    run = out / "temporal_feat"
    if not _finished(run):
        Trainer(cfg, run, resume=(run / "latest.pt").exists()).run()
    else:
        print(f"done already: {run}")

    next_stage("evaluation on the held-out synthetic sequences")
    ckpt = run / "latest.pt"
    depth = evaluate_depth_checkpoint(ckpt, out_dir=out / "eval_depth", progress=False, overwrite=True)
    vo = evaluate_vo_checkpoint(ckpt, out_dir=out / "eval_vo", progress=False, overwrite=True)

    _print_results(depth, vo, run, out)
    print(f"\nrun directory: {run}   (total {time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
