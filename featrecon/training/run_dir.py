"""Run directories of both trainers: logs that survive kills, strict JSON records.

A run directory holds ``latest.pt``, ``metrics.jsonl``, ``val.jsonl``, ``config.yaml``,
``run.json`` and ``summary.json`` (see :mod:`featrecon.training.trainer`). Before a run
(re)starts, :func:`prepare_run_dir` removes the temp files a killed process left and drops
log records past the checkpoint the run continues from, so every step is logged once.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from featrecon.checkpoint import LATEST
from featrecon.io import atomic_write_text, remove_stale_temps


def json_safe(obj):
    """Non-finite floats -> None (strict JSON), recursively through dicts and lists."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def prepare_run_dir(out: Path, step: int) -> None:
    """Before a (re)started run writes: remove temp files a killed process left, and drop
    log records past ``step`` (the checkpoint the run continues from)."""
    for name in (LATEST, "metrics.jsonl", "val.jsonl", "config.yaml", "run.json", "summary.json"):
        remove_stale_temps(out / name)
    for name in ("metrics.jsonl", "val.jsonl"):
        truncate_jsonl(out / name, step)


def truncate_jsonl(path: Path, step: int) -> None:
    """Drop records logged after ``step`` (they belong to the part of the run that is redone)."""
    if not path.exists():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line).get("step", 0) <= step:
                keep.append(line)
        except ValueError:
            continue  # a line cut by a kill
    atomic_write_text(path, "".join(k + "\n" for k in keep))
