"""TensorBoard event files of a run: ``<run>/tensorboard/events.out.tfevents.*``.

``tensorboard --logdir runs`` then shows every run below ``runs/``: each number a trainer
logs (the ``metrics.jsonl`` records: losses, learning rate, speed, health, validation) as a
scalar at its step, and the training panels as images. The JSONL log stays the record the
project's own tools read; the events are for watching.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["EventLog", "EVENTS_DIR"]

EVENTS_DIR = "tensorboard"


class EventLog:
    """Writes scalars and images for one run directory (rank 0 only; a no-op when disabled)."""

    def __init__(self, run_dir, enabled: bool = True) -> None:
        self._writer = None
        if enabled:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(log_dir=str(Path(run_dir) / EVENTS_DIR))

    def scalars(self, step: int, record: dict, prefix: str = "") -> None:
        """Every finite number of ``record`` (bools and the ``step`` key aside) as ``prefix + key``;
        nested mappings become ``prefix + key/inner``."""
        if self._writer is None:
            return
        for key, value in record.items():
            if key == "step" or isinstance(value, bool):
                continue
            if isinstance(value, dict):
                self.scalars(step, value, f"{prefix}{key}/")
            elif isinstance(value, (int, float)) and math.isfinite(float(value)):
                self._writer.add_scalar(f"{prefix}{key}", float(value), int(step))

    def image(self, tag: str, image: np.ndarray, step: int) -> None:
        """``image``: an (H, W, 3) uint8 RGB array (a training panel)."""
        if self._writer is not None:
            self._writer.add_image(tag, np.ascontiguousarray(image), int(step), dataformats="HWC")

    def flush(self) -> None:
        if self._writer is not None:
            self._writer.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
