"""Shards -> padded, masked torch batches (the input every model and baseline takes).

A :class:`Batch` puts the target at agent index 0, followed by its neighbours, so the
encoder sees one agent set. Padding is zero and every padded entry is masked out.

Shapes (B samples, N agents incl. target, L lane segments, H history, F future,
P points per lane segment):

- ``agent_history`` [B, N, H, 2], ``agent_history_mask`` [B, N, H], ``agent_mask`` [B, N],
  ``agent_type`` [B, N] (long; padded with 0, masked by ``agent_mask``)
- ``lane_points`` [B, L, P, 2], ``lane_point_mask`` [B, L, P], ``lane_mask`` [B, L],
  ``lane_is_connector`` / ``lane_has_predecessor`` [B, L] (float 0/1)
- ``future`` [B, F, 2], ``future_mask`` [B, F], ``lane_label`` [B, F] (-1 = none)
- ``lane_predecessor`` [B, L] (long; index of the predecessor segment in the sample, -1 none)
- ``heading`` [B]: the target's current heading in the batch frame (pi/2 in the agent
  frame, the global yaw in the translate frame)
- ``origin`` [B, 2] (float64), ``rotation`` [B] (float64), ``sample_id`` list[str]
- ``step_s``: seconds between two history / future points (the shards' time grid)

Every float array of a sample and a batch is float32 but ``origin``, ``rotation`` and
``heading`` (float64), whatever float type the shards store (``float64`` for AV2, see
:mod:`trajbench.schema.precision`).

H and F are the lengths of the shards' time grid (:class:`trajbench.schema.TimeGrid`,
:attr:`ShardDataset.grid`), read from the shards; a batch holds samples of one grid.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from trajbench import schema
from trajbench.core.errors import ConfigError, DataError


@dataclass
class Batch:
    agent_history: torch.Tensor
    agent_history_mask: torch.Tensor
    agent_mask: torch.Tensor
    agent_type: torch.Tensor
    lane_points: torch.Tensor
    lane_point_mask: torch.Tensor
    lane_mask: torch.Tensor
    lane_is_connector: torch.Tensor
    lane_has_predecessor: torch.Tensor
    future: torch.Tensor
    future_mask: torch.Tensor
    lane_label: torch.Tensor
    origin: torch.Tensor
    rotation: torch.Tensor
    sample_id: list[str]
    location: list[str]
    lane_predecessor: torch.Tensor | None = None  # filled with -1 when not given
    heading: torch.Tensor | None = None  # filled with pi/2 (agent frame) when not given
    # seconds per step; a Batch built by hand without one is on the nuScenes grid
    step_s: float = schema.NUSCENES_GRID.step_s

    def __post_init__(self) -> None:
        if self.lane_predecessor is None:
            self.lane_predecessor = torch.full(self.lane_mask.shape, -1, dtype=torch.long)
        if self.heading is None:
            self.heading = torch.full((self.future.shape[0],), math.pi / 2, dtype=torch.float64)

    @property
    def size(self) -> int:
        return int(self.future.shape[0])

    @property
    def target_history(self) -> torch.Tensor:
        """[B, H, 2] the target's history (agent 0)."""
        return self.agent_history[:, 0]

    @property
    def target_history_mask(self) -> torch.Tensor:
        return self.agent_history_mask[:, 0]

    def to(self, device: torch.device | str) -> Batch:
        moved: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            moved[f.name] = value.to(device) if isinstance(value, torch.Tensor) else value
        return Batch(**moved)


class ShardDataset(torch.utils.data.Dataset):
    """All samples of one split of a converted dataset, held as reshaped numpy arrays.

    ``max_agents`` / ``max_lanes`` cap what a sample contributes (nearest first: the
    converters already order neighbours and lane segments by distance to the target).
    """

    def __init__(
        self,
        root: Path | str,
        split: str,
        max_agents: int = schema.MAX_AGENTS,
        max_lanes: int = schema.MAX_LANES,
        indices: Sequence[int] | None = None,
    ) -> None:
        table = schema.read_split(Path(root), split)
        self.root = Path(root)
        self.split = split
        self.lane_segment_points = schema.lane_segment_points_of(table)
        self.grid = schema.time_grid_of(table)
        self.max_agents = max_agents
        self.max_lanes = max_lanes
        # float32 arrays whatever the shards store (a float64 shard, AV2's, is rounded
        # to the nearest float32 here: models train in float32)
        samples = [schema.reshape_row(row, self.lane_segment_points) for row in table.to_pylist()]
        if indices is not None:
            samples = [samples[i] for i in indices]
        if not samples:
            raise DataError(f"{root}/{split}: the split holds no samples")
        self.samples = samples

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> dict[str, Any]:
        return self.samples[index]

    def collate(self, samples: Sequence[dict[str, Any]]) -> Batch:
        return collate(
            samples, self.lane_segment_points, self.max_agents, self.max_lanes, self.grid.step_s
        )

    def batches(self, batch_size: int) -> Iterator[Batch]:
        for start in range(0, len(self), batch_size):
            yield self.collate(self.samples[start : start + batch_size])


def collate(
    samples: Sequence[dict[str, Any]],
    lane_segment_points: int,
    max_agents: int = schema.MAX_AGENTS,
    max_lanes: int = schema.MAX_LANES,
    step_s: float = schema.NUSCENES_GRID.step_s,
) -> Batch:
    """Pad a list of reshaped samples (see :func:`trajbench.schema.reshape_row`) of one
    time grid: H and F are the samples' own lengths, ``step_s`` their step."""
    b = len(samples)
    h, f, p = (
        len(samples[0]["target_history_mask"]),
        len(samples[0]["target_future_mask"]),
        lane_segment_points,
    )
    for s in samples:
        if len(s["target_history_mask"]) != h or len(s["target_future_mask"]) != f:
            raise DataError(
                f"sample {s['sample_id']}: {len(s['target_history_mask'])} history / "
                f"{len(s['target_future_mask'])} future steps, the batch's first has {h} / {f}; "
                "one batch holds one time grid"
            )
    n = max(1, min(max_agents, 1 + max(int(s["neighbor_count"]) for s in samples)))
    lanes = max(1, min(max_lanes, max(int(s["lane_count"]) for s in samples)))

    agent_history = np.zeros((b, n, h, 2), np.float32)
    agent_history_mask = np.zeros((b, n, h), bool)
    agent_type = np.zeros((b, n), np.int64)
    lane_points = np.zeros((b, lanes, p, 2), np.float32)
    lane_point_mask = np.zeros((b, lanes, p), bool)
    lane_is_connector = np.zeros((b, lanes), np.float32)
    lane_has_predecessor = np.zeros((b, lanes), np.float32)
    lane_predecessor = np.full((b, lanes), -1, np.int64)
    heading = np.zeros((b,), np.float64)
    future = np.zeros((b, f, 2), np.float32)
    future_mask = np.zeros((b, f), bool)
    lane_label = np.full((b, f), -1, np.int64)
    origin = np.zeros((b, 2), np.float64)
    rotation = np.zeros((b,), np.float64)

    for i, s in enumerate(samples):
        agent_history[i, 0] = s["target_history"]
        agent_history_mask[i, 0] = s["target_history_mask"]
        agent_type[i, 0] = int(s["target_type"])
        k = min(int(s["neighbor_count"]), n - 1)
        if k:
            agent_history[i, 1 : 1 + k] = s["neighbor_history"][:k]
            agent_history_mask[i, 1 : 1 + k] = s["neighbor_history_mask"][:k]
            agent_type[i, 1 : 1 + k] = s["neighbor_type"][:k]
        m = min(int(s["lane_count"]), lanes)
        if m:
            lane_points[i, :m] = s["lane_points"][:m]
            lane_point_mask[i, :m] = s["lane_point_mask"][:m]
            lane_is_connector[i, :m] = s["lane_is_connector"][:m]
            lane_has_predecessor[i, :m] = s["lane_has_predecessor"][:m]
            pred = np.asarray(s["lane_predecessor"][:m], np.int64)
            lane_predecessor[i, :m] = np.where(pred < m, pred, -1)
        future[i] = s["target_future"]
        future_mask[i] = s["target_future_mask"]
        labels = np.asarray(s["lane_label"], np.int64)
        lane_label[i] = np.where(labels < m, labels, -1)  # a label beyond the cap is unknown
        origin[i] = (s["origin_x"], s["origin_y"])
        rotation[i] = s["rotation"]
        # local heading = global yaw + rotation (pi/2 in the agent frame)
        heading[i] = float(s["origin_yaw"]) + float(s["rotation"])

    agent_mask = agent_history_mask.any(axis=-1)
    lane_mask = lane_point_mask.any(axis=-1)
    return Batch(
        agent_history=torch.from_numpy(agent_history),
        agent_history_mask=torch.from_numpy(agent_history_mask),
        agent_mask=torch.from_numpy(agent_mask),
        agent_type=torch.from_numpy(agent_type),
        lane_points=torch.from_numpy(lane_points),
        lane_point_mask=torch.from_numpy(lane_point_mask),
        lane_mask=torch.from_numpy(lane_mask),
        lane_is_connector=torch.from_numpy(lane_is_connector),
        lane_has_predecessor=torch.from_numpy(lane_has_predecessor),
        lane_predecessor=torch.from_numpy(lane_predecessor),
        heading=torch.from_numpy(heading),
        future=torch.from_numpy(future),
        future_mask=torch.from_numpy(future_mask),
        lane_label=torch.from_numpy(lane_label),
        origin=torch.from_numpy(origin),
        rotation=torch.from_numpy(rotation),
        sample_id=[str(s["sample_id"]) for s in samples],
        location=[str(s["location"]) for s in samples],
        step_s=float(step_s),
    )


def pin_batch(batch: Batch) -> Batch:
    """``batch`` with every tensor copied to page-locked memory (faster, asynchronous
    host-to-GPU copies with ``non_blocking=True``); needs CUDA."""
    moved: dict[str, Any] = {}
    for f in fields(batch):
        value = getattr(batch, f.name)
        moved[f.name] = value.pin_memory() if isinstance(value, torch.Tensor) else value
    return Batch(**moved)


class _PinnedBatches:
    """An iterable over a DataLoader's batches, each pinned in the calling process."""

    def __init__(self, loader: torch.utils.data.DataLoader) -> None:
        self.loader = loader

    def __len__(self) -> int:
        return len(self.loader)

    def __iter__(self) -> Iterator[Batch]:
        for batch in self.loader:
            yield pin_batch(batch)


def make_loader(
    dataset: ShardDataset,
    batch_size: int,
    workers: int = 0,
    pin_memory: bool = False,
    seed: int = 0,
    shuffle: bool = False,
    drop_last: bool = False,
    prefetch_factor: int = 2,
) -> Iterable[Batch]:
    """Batches of ``dataset`` (its caps, its :meth:`ShardDataset.collate`), re-iterable per epoch.

    ``workers`` = 0 collates in the calling process; ``workers`` = W > 0 runs W forked
    worker processes (kept across epochs) that each collate up to ``prefetch_factor``
    batches ahead. The order is the same for every W: sequential, or with ``shuffle``
    one permutation per epoch from a ``torch.Generator`` seeded with ``seed``.
    ``pin_memory`` copies each batch to page-locked memory (CUDA only; ConfigError
    without it). ``benchmarks/loader.py`` measures which setting is faster.
    """
    if batch_size < 1 or workers < 0 or prefetch_factor < 1:
        raise ConfigError(
            f"batch_size and prefetch_factor must be >= 1 and workers >= 0 "
            f"(got {batch_size}, {prefetch_factor}, {workers})"
        )
    if pin_memory and not torch.cuda.is_available():
        raise ConfigError("pin_memory needs CUDA, which this machine does not have")
    extra: dict[str, Any] = {}
    if workers:
        extra = {
            "num_workers": workers,
            "prefetch_factor": prefetch_factor,
            "persistent_workers": True,
            "multiprocessing_context": "fork",  # the samples are shared, not pickled
        }
    loader = torch.utils.data.DataLoader(
        dataset,
        batch_size=batch_size,
        shuffle=shuffle,
        generator=torch.Generator().manual_seed(seed),
        collate_fn=dataset.collate,
        drop_last=drop_last,
        **extra,
    )
    return _PinnedBatches(loader) if pin_memory else loader


def nested_subset(num_samples: int, fraction: float, seed: int) -> list[int]:
    """Indices of a seeded ``fraction`` of ``num_samples``, nested across fractions.

    One seeded permutation is drawn and its first ``ceil(fraction * n)`` entries are
    taken, so for the same seed the 10 % subset lies inside the 20 % one, and so on.
    Returned sorted so that the data order does not depend on the fraction.
    """
    if not 0.0 < fraction <= 1.0:
        raise DataError(f"fraction must be in (0, 1], got {fraction}")
    order = np.random.default_rng(seed).permutation(num_samples)
    count = max(1, int(np.ceil(fraction * num_samples - 1e-9)))
    return sorted(int(i) for i in order[:count])
