"""A training run's progress: a Rich bar on a terminal, plain lines in a log file.

On a terminal: the bar (steps, loss, samples/s, elapsed, ETA) and one printed line per
evaluation. Elsewhere (output sent to a file or a pipe): one
:class:`~trajbench.core.progress.ProgressLog` line when the run starts, one per
evaluation and one when it ends, each with elapsed time and ETA.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

from trajbench.core.progress import ProgressLog, is_terminal
from trajbench.harness.experiment.events import EventLog
from trajbench.harness.experiment.runtime import _progress


class TrainProgress:
    """Progress of one run of ``total_steps`` steps, ``start_step`` of them already done,
    and its TensorBoard events (:class:`~trajbench.harness.experiment.events.EventLog`,
    written by the main rank whether or not progress is shown)."""

    def __init__(
        self, enabled: bool, out: Path, total_steps: int, start_step: int, main: bool = True
    ) -> None:
        name = out.name
        self.events = EventLog(out, enabled=main)
        self.terminal = is_terminal()
        self.enabled = enabled
        self.total_steps = total_steps
        self.bar = _progress(enabled and self.terminal)
        self.log = ProgressLog(
            f"train {name}",
            total_steps,
            "steps",
            enabled=enabled and not self.terminal,
            done=start_step,
        )
        self.start_step = start_step
        self.task: Any = None

    def __enter__(self) -> TrainProgress:
        self.bar.__enter__()
        self.task = self.bar.add_task(
            "steps", total=self.total_steps, completed=self.start_step, loss="-", rate="-"
        )
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        trace: TracebackType | None,
    ) -> None:
        self.bar.__exit__(kind, error, trace)
        self.events.close()

    def started(self, text: str) -> None:
        """The run starts (or resumes at ``start_step``)."""
        self.log.line(f"start ({text})", done=self.start_step)

    def advanced(self, loss: float, samples_per_second: float) -> None:
        """One optimizer step done (the bar only)."""
        self.bar.update(self.task, advance=1, loss=f"{loss:.3f}", rate=f"{samples_per_second:.0f}")

    def recorded(self, row: Mapping[str, Any]) -> None:
        """An evaluation's metrics.json row, for the TensorBoard events."""
        self.events.evaluation(row)

    def evaluated(self, step: int, text: str) -> None:
        """An evaluation at ``step``: a line under the bar, or a log line."""
        if not self.enabled:
            return
        if self.terminal:
            self.bar.console.print(
                f"step {step}/{self.total_steps}: {text}", highlight=False, markup=False
            )
        self.log.line(text, done=step)

    def ended(self, step: int, text: str) -> None:
        """The run has written DONE."""
        self.log.line(f"end, {text}", done=step)
