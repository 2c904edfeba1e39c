"""TensorBoard event files beside ``metrics.csv`` (``RUN/tensorboard/``), when the optional
``tensorboard`` package imports (``pip install trajbench[tensorboard]``); without it
nothing is written and ``metrics.csv`` / ``trajbench curves`` hold the same numbers.

At each evaluation: ``train/<loss>`` (mean since the previous evaluation), ``lr``,
``train/samples_per_second`` and ``select/<metric>`` (the selection split's), at the
optimizer step."""

from __future__ import annotations

import importlib.util
from collections.abc import Mapping
from pathlib import Path
from typing import Any

EVENTS_DIR = "tensorboard"


def tensorboard_available() -> bool:
    """Whether the ``tensorboard`` package is installed (torch's writer needs it)."""
    return importlib.util.find_spec("tensorboard") is not None


class EventLog:
    """Writes one evaluation's scalars; a no-op when disabled or tensorboard is missing."""

    def __init__(self, run_dir: Path, enabled: bool = True) -> None:
        self.writer: Any = None
        if enabled and tensorboard_available():
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(log_dir=str(Path(run_dir) / EVENTS_DIR))

    def evaluation(self, row: Mapping[str, Any]) -> None:
        """One metrics.json row (step, lr, train, select, train_samples_per_second)."""
        if self.writer is None:
            return
        step = int(row["step"])
        self.writer.add_scalar("lr", float(row["lr"]), step)
        self.writer.add_scalar(
            "train/samples_per_second", float(row["train_samples_per_second"]), step
        )
        for group in ("train", "select"):
            for key, value in (row.get(group) or {}).items():
                self.writer.add_scalar(f"{group}/{key}", float(value), step)
        self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
