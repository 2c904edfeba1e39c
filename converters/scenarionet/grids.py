"""The time grid a ScenarioNet conversion writes: ``nuscenes`` (2 Hz keyframes) or ``native``.

ScenarioNet stores every scenario at 10 Hz (step ``s`` at ``0.1 s``). A
:class:`SampleGrid` says which of those steps a sample reads: the grid points are
``stride`` steps apart, the history holds ``history_steps`` of them (the current step
last) and the future ``future_steps``, so a sample at step ``s`` reads

    history  s - stride * (H - 1), ..., s - stride, s
    future   s + stride, ..., s + stride * F

and the current steps ``s`` are either every :data:`STEPS_PER_KEYFRAME`-th step from 0
(the 2 Hz keyframes, ``keyframes=True``) or the one step the scenario names as its
current time (``metadata.current_time_index``, else ``default_current_step``).

``--time-grid nuscenes`` (the default, :data:`NUSCENES_SAMPLING`): stride 5, 5 + 12
points at 0.5 s, samples at every keyframe, for every dataset.

``--time-grid native`` keeps the source benchmark's own clock and lengths, chosen by
the scenario's ``metadata.dataset`` (lower case) as :data:`NATIVE_RULES` lists:

==========  ========  =======================  ======  ==========================
dataset     step (s)  history (current incl.)  future  current steps
==========  ========  =======================  ======  ==========================
nuscenes    0.1       21 (2 s)                 60      every keyframe (5th step)
waymo       0.1       11 (1 s)                 80      current_time_index (10)
av2         0.1       50 (4.9 s)               60      current_time_index (49)
==========  ========  =======================  ======  ==========================

A shard folder has one grid, so every scenario of a native conversion must resolve to
the same one; another dataset name, or a mix of grids, is a :class:`ConfigError`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from trajbench.converters.scenarionet.scenario import STEP_SECONDS, STEPS_PER_KEYFRAME, Scenario
from trajbench.core.errors import ConfigError
from trajbench.schema import NUSCENES_GRID, TimeGrid

TIME_GRIDS = ("nuscenes", "native")


@dataclass(frozen=True)
class SampleGrid:
    """Which 10 Hz steps a sample reads (module docstring): ``stride`` steps between
    points, the lengths of ``grid``, current steps at the keyframes or at the scenario's
    current time."""

    name: str  # "nuscenes" | "native"
    dataset: str  # the rule's dataset ("*" for the nuScenes grid)
    grid: TimeGrid
    stride: int
    keyframes: bool
    default_current_step: int | None = None

    def history_steps(self, step: int) -> np.ndarray:
        """10 Hz steps of the history of current step ``step``, oldest first (may be < 0)."""
        return step - self.stride * np.arange(self.grid.history_steps - 1, -1, -1)

    def future_steps(self, step: int) -> np.ndarray:
        """10 Hz steps of the future of current step ``step``."""
        return step + self.stride * np.arange(1, self.grid.future_steps + 1)

    def current_steps(self, scenario: Scenario) -> Sequence[int]:
        """The scenario's candidate current steps: keyframes, or its one current time."""
        if self.keyframes:
            return range(0, scenario.length, STEPS_PER_KEYFRAME)
        step = scenario.current_time_index
        if step is None:
            step = self.default_current_step
        assert step is not None
        return [step] if 0 <= step < scenario.length else []

    def to_json(self) -> dict[str, Any]:
        return {
            "time_grid": self.name,
            "dataset_rule": self.dataset,
            **self.grid.to_json(),
            "stride_steps": self.stride,
            "current_steps": (
                f"every {STEPS_PER_KEYFRAME}th step from 0 (the keyframes)"
                if self.keyframes
                else f"metadata.current_time_index, else {self.default_current_step}"
            ),
        }


NUSCENES_SAMPLING = SampleGrid(
    name="nuscenes",
    dataset="*",
    grid=NUSCENES_GRID,
    stride=STEPS_PER_KEYFRAME,
    keyframes=True,
)

NATIVE_RULES: dict[str, SampleGrid] = {
    "nuscenes": SampleGrid("native", "nuscenes", TimeGrid(STEP_SECONDS, 21, 60), 1, True),
    "waymo": SampleGrid("native", "waymo", TimeGrid(STEP_SECONDS, 11, 80), 1, False, 10),
    "av2": SampleGrid("native", "av2", TimeGrid(STEP_SECONDS, 50, 60), 1, False, 49),
}


def sample_grid(time_grid: str, datasets: Sequence[tuple[str, str]]) -> SampleGrid:
    """The grid of a conversion: ``time_grid`` (``nuscenes`` | ``native``) and the
    ``(file, metadata.dataset)`` of each scenario (module docstring's rule)."""
    if time_grid not in TIME_GRIDS:
        raise ConfigError(f"--time-grid must be one of {TIME_GRIDS}, got {time_grid!r}")
    if time_grid == "nuscenes":
        return NUSCENES_SAMPLING
    chosen: SampleGrid | None = None
    first_file = ""
    for file, dataset in datasets:
        rule = NATIVE_RULES.get(dataset.lower())
        if rule is None:
            raise ConfigError(
                f"{file}: dataset {dataset!r} has no native time grid (known: "
                f"{sorted(NATIVE_RULES)}); use --time-grid nuscenes"
            )
        if chosen is None:
            chosen, first_file = rule, file
        elif rule.grid != chosen.grid:
            raise ConfigError(
                f"{file}: dataset {dataset!r} is on {rule.grid.describe()}, but {first_file} "
                f"({chosen.dataset}) is on {chosen.grid.describe()}; a shard folder has one "
                "grid: convert them separately or use --time-grid nuscenes"
            )
    assert chosen is not None, "discover_scenarios finds at least one scenario"
    return chosen
