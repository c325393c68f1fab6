"""The suite's event log ``OUT/ablation_log.jsonl``: one JSON object per line, appended by every step
process (:func:`log_event`) and read back by the runner and the report (:func:`read_log`)."""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

__all__ = ["LOG_NAME", "log_event", "read_log"]

LOG_NAME = "ablation_log.jsonl"


def log_event(out, step: str, event: str, **extra) -> None:
    """Append one JSON line to ``OUT/ablation_log.jsonl`` (a single O_APPEND write)."""
    rec = {"time": time.time(), "pid": os.getpid(), "step": step, "event": event, **extra}
    Path(out).mkdir(parents=True, exist_ok=True)
    fd = os.open(Path(out) / LOG_NAME, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, (json.dumps(rec, default=str) + "\n").encode())
    finally:
        os.close(fd)


def read_log(out) -> list[dict]:
    """The events of ``OUT/ablation_log.jsonl`` (lines cut by a kill are dropped)."""
    path = Path(out) / LOG_NAME
    events = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                events.append(json.loads(line))
            except ValueError:
                continue
    return events
