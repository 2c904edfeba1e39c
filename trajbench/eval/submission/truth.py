"""The ground truth a submission is scored against: one row per target of a split.

:class:`GroundTruth` holds, per target (a shard row): its ``sample_id``, the keys each
benchmark names it by, and its future in the global frame with the validity mask.

- nuScenes: ``(instance, sample)`` = the row's ``instance_token`` and ``sample_token``
  (the devkit's ``<instance>_<sample>`` entry of the prediction split).
- AV2: ``(scenario_id, track_id)`` = the row's ``scene_name`` and ``instance_token``
  (a converter of AV2 scenarios writes the scenario id and the track id there; a
  scenario with several target rows is a multi-agent scenario, one row per scored track).

The future steps F come from the data (the list lengths in the shards), never from a
constant: 12 for nuScenes at 2 Hz, 60 for AV2 at 10 Hz. Global positions are
``g = R(-rotation) @ local + origin`` (:func:`trajbench.core.geometry.to_global_batch`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from trajbench import schema
from trajbench.core.arrays import NDArrayAny
from trajbench.core.errors import DataError
from trajbench.core.geometry import to_global_batch

TRUTH_COLUMNS = (
    "sample_id",
    "scene_name",
    "instance_token",
    "sample_token",
    "origin_x",
    "origin_y",
    "rotation",
    "target_future",
    "target_future_mask",
)


@dataclass(frozen=True)
class GroundTruth:
    """Targets of one split. ``future`` [N, F, 2] global (float64), ``mask`` [N, F]."""

    where: str
    sample_id: list[str]
    instance: list[str]
    sample: list[str]
    scenario: list[str]
    track: list[str]
    future: NDArrayAny = field(repr=False)
    mask: NDArrayAny = field(repr=False)

    def __post_init__(self) -> None:
        n = len(self.sample_id)
        lengths = {len(v) for v in (self.instance, self.sample, self.scenario, self.track)}
        if (
            lengths != {n}
            or self.future.shape[:1] != (n,)
            or self.mask.shape != self.future.shape[:2]
        ):
            raise ValueError(f"{self.where}: ground-truth arrays of different lengths")
        if self.future.ndim != 3 or self.future.shape[-1] != 2:
            raise ValueError(f"{self.where}: future must be [N, F, 2], got {self.future.shape}")
        if len(set(self.sample_id)) != n:
            raise DataError(f"{self.where}: a sample id appears more than once")

    @property
    def future_steps(self) -> int:
        return int(self.future.shape[1])

    def __len__(self) -> int:
        return len(self.sample_id)

    @classmethod
    def from_arrays(
        cls,
        where: str,
        sample_id: Sequence[str],
        future: Any,
        mask: Any | None = None,
        *,
        instance: Sequence[str] | None = None,
        sample: Sequence[str] | None = None,
        scenario: Sequence[str] | None = None,
        track: Sequence[str] | None = None,
    ) -> GroundTruth:
        """From global futures [N, F, 2]; absent keys default to the sample ids."""
        ids = [str(i) for i in sample_id]
        gt = np.asarray(future, np.float64)
        valid = np.ones(gt.shape[:2], bool) if mask is None else np.asarray(mask, bool)
        return cls(
            where,
            ids,
            [str(v) for v in (instance or ids)],
            [str(v) for v in (sample or ids)],
            [str(v) for v in (scenario or ids)],
            [str(v) for v in (track or ids)],
            gt,
            valid,
        )

    @classmethod
    def from_shards(cls, root: Path | str, split: str) -> GroundTruth:
        """The targets of ``root``/``split`` (checked shards, manifest counts)."""
        root = Path(root)
        table = schema.read_split_columns(root, split, TRUTH_COLUMNS)
        where = f"{root}/{split}"
        n = table.num_rows
        if n == 0:
            raise DataError(f"{where}: no samples to score against")
        mask = _fixed_lists(table.column("target_future_mask"), where, "target_future_mask", bool)
        steps = mask.shape[1]
        local = _fixed_lists(table.column("target_future"), where, "target_future", np.float64)
        if local.shape[1] != 2 * steps:
            raise DataError(
                f"{where}: target_future has {local.shape[1]} values, expected {2 * steps}"
            )
        origin = np.stack(
            [table.column("origin_x").to_numpy(), table.column("origin_y").to_numpy()], axis=1
        )
        future = to_global_batch(
            local.reshape(n, steps, 2), origin, table.column("rotation").to_numpy()
        )
        strings = {c: [str(v) for v in table.column(c).to_pylist()] for c in TRUTH_COLUMNS[:4]}
        return cls(
            where,
            strings["sample_id"],
            strings["instance_token"],
            strings["sample_token"],
            strings["scene_name"],
            strings["instance_token"],
            future,
            mask,
        )


def _fixed_lists(column: pa.ChunkedArray, where: str, name: str, dtype: Any) -> NDArrayAny:
    """A list column whose rows all have the same length, as [N, length]."""
    array = column.combine_chunks()
    lengths = array.value_lengths().to_numpy(zero_copy_only=False)
    if len(set(lengths.tolist())) > 1:
        raise DataError(f"{where}: {name} lists differ in length across samples")
    values = array.flatten().to_numpy(zero_copy_only=False).astype(dtype)
    result: NDArrayAny = values.reshape(len(array), int(lengths[0]) if len(lengths) else 0)
    return result
