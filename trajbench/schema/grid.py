"""The time grid of a shard folder: the step in seconds, the history and future lengths.

Every dataset keeps its own clock. A sample's target history holds ``history_steps``
points (oldest first, the current step last) spaced ``step_s`` seconds apart, and its
future ``future_steps`` points, the first one ``step_s`` after the current step, so the
horizon is ``future_steps * step_s`` seconds:

==============================  ========  =======  ======  =========
grid                            step (s)  history  future  horizon
==============================  ========  =======  ======  =========
nuScenes prediction (2 Hz)      0.5       5        12      6 s
Argoverse 2 motion forecasting  0.1       50       60      6 s
Waymo Open Motion (native)      0.1       11       80      8 s
==============================  ========  =======  ======  =========

The manifest records the grid (``time_grid``) and each shard its lengths; a schema 1.0
folder, written before grids were recorded, is on the nuScenes grid.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from trajbench.core.errors import DataError


@dataclass(frozen=True)
class TimeGrid:
    """``step_s`` seconds between points; ``history_steps`` (current included) and
    ``future_steps`` points per sample."""

    step_s: float
    history_steps: int
    future_steps: int

    def __post_init__(self) -> None:
        if not (math.isfinite(self.step_s) and self.step_s > 0):
            raise DataError(f"time grid: step must be a finite number > 0 s, got {self.step_s}")
        if self.history_steps < 1 or self.future_steps < 1:
            raise DataError(
                f"time grid: history and future steps must be >= 1, got "
                f"{self.history_steps} and {self.future_steps}"
            )

    @property
    def rate_hz(self) -> float:
        """Points per second, ``1 / step_s``."""
        return 1.0 / self.step_s

    @property
    def horizon_s(self) -> float:
        """Seconds from the current step to the last future point, ``future_steps * step_s``."""
        return self.future_steps * self.step_s

    def to_json(self) -> dict[str, Any]:
        return {
            "step_s": self.step_s,
            "history_steps": self.history_steps,
            "future_steps": self.future_steps,
        }

    @classmethod
    def from_json(cls, value: Any, where: str) -> TimeGrid:
        """The grid of a ``time_grid`` object; DataError naming ``where`` otherwise."""
        if not isinstance(value, Mapping) or set(value) != {
            "step_s",
            "history_steps",
            "future_steps",
        }:
            raise DataError(
                f"{where}: field 'time_grid' must be "
                f'{{"step_s": <s>, "history_steps": <n>, "future_steps": <n>}}, got {value!r}'
            )
        step, history, future = value["step_s"], value["history_steps"], value["future_steps"]
        if not isinstance(step, (int, float)) or isinstance(step, bool):
            raise DataError(f"{where}: time_grid.step_s must be a number, got {step!r}")
        for name, count in (("history_steps", history), ("future_steps", future)):
            if not isinstance(count, int) or isinstance(count, bool):
                raise DataError(f"{where}: time_grid.{name} must be an integer, got {count!r}")
        try:
            return cls(float(step), history, future)
        except DataError as error:
            raise DataError(f"{where}: {error}") from None

    def describe(self) -> str:
        """``0.5 s x (5 + 12)``: step, history and future steps, for messages and tables."""
        return f"{self.step_s:g} s x ({self.history_steps} + {self.future_steps})"


NUSCENES_GRID = TimeGrid(step_s=0.5, history_steps=5, future_steps=12)
AV2_GRID = TimeGrid(step_s=0.1, history_steps=50, future_steps=60)
WAYMO_GRID = TimeGrid(step_s=0.1, history_steps=11, future_steps=80)
