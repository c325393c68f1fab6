"""``featrecon train-task NAME``: train any registered task with the one run loop.

A task (:class:`featrecon.training.task.Task`, registered through ``featrecon_register_tasks``:
featrecon's ``depth_vo``, ``descriptor`` and ``featdepth``, or a plugin's) gets the run directory,
``--resume``, stop signals (a checkpoint, then exit 128 + signum), the non-finite-step policy,
schedule, AMP, clipping, DDP under ``torchrun`` and the logs of every featrecon run. The config
is the packaged defaults <- ``--config`` <- flags <- ``--set``, the task's own section included.
"""
from __future__ import annotations

import json

from featrecon.config import flag_updates, load_config
from featrecon.plugins import plugin_context

NAME = "train-task"
HELP = "train a registered training task (featrecon plugins lists them) with resume, signals and logs"
EXAMPLE = "featrecon train-task featdepth --out runs/featdepth --set featdepth.steps=500"


def add_arguments(p) -> None:
    p.add_argument("task", metavar="TASK", help="registered task name (featrecon plugins lists them)")
    p.add_argument("--config", metavar="CFG", help="YAML config or packaged name")
    p.add_argument("--data-root", metavar="DIR", help="dataset root (sets data.root)")
    p.add_argument("--out", metavar="RUN_DIR", help="run directory (default: runs/TASK)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its latest checkpoint")
    p.add_argument("--device", help="cpu | cuda | cuda:N (sets train.device)")


def run(args) -> int:
    from featrecon.training.run import Run  # lazy: keeps featrecon --help free of torch

    entry = plugin_context().tasks.get(args.task)  # an unknown name: one line naming the known ones
    updates = flag_updates({"data.root": args.data_root, "train.device": args.device})
    cfg = load_config(args.config, args.overrides, updates=updates)
    out = args.out or f"runs/{args.task}"
    summary = Run(entry.factory(cfg), out, resume=args.resume).run()
    print(json.dumps({"task": args.task, "step": summary["step"], "finished": summary["finished"],
                      "checkpoint": summary["checkpoint"]}))
    return 128 + int(summary["interrupted_by"]) if summary["interrupted_by"] else 0
