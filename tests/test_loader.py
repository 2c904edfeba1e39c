"""Batches: :func:`trajbench.data.collate` equals the per-sample reference bit for bit, and
:func:`trajbench.data.make_loader` gives the same batches with and without workers."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest
import torch
from shard_fixtures import write_shard_folder

from trajbench import schema
from trajbench.core.errors import ConfigError
from trajbench.data import Batch, ShardDataset, collate, make_loader


def reference_collate(
    samples: Sequence[dict[str, Any]], lane_segment_points: int, max_agents: int, max_lanes: int
) -> Batch:
    """trajbench.data.collate as of commit f82bb88 (sample by sample), kept as the reference."""
    b = len(samples)
    h, f, p = schema.HISTORY_STEPS, schema.FUTURE_STEPS, lane_segment_points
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
        lane_label[i] = np.where(labels < m, labels, -1)
        origin[i] = (s["origin_x"], s["origin_y"])
        rotation[i] = s["rotation"]
        heading[i] = float(s["origin_yaw"]) + float(s["rotation"])
    return Batch(
        agent_history=torch.from_numpy(agent_history),
        agent_history_mask=torch.from_numpy(agent_history_mask),
        agent_mask=torch.from_numpy(agent_history_mask.any(axis=-1)),
        agent_type=torch.from_numpy(agent_type),
        lane_points=torch.from_numpy(lane_points),
        lane_point_mask=torch.from_numpy(lane_point_mask),
        lane_mask=torch.from_numpy(lane_point_mask.any(axis=-1)),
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
    )


def assert_same(a: Batch, b: Batch) -> None:
    """Every field equal: same dtype, shape and bytes (NaN-safe), same ids."""
    for name, value in vars(a).items():
        other = getattr(b, name)
        if isinstance(value, torch.Tensor):
            assert value.dtype == other.dtype and value.shape == other.shape, name
            assert value.numpy().tobytes() == other.numpy().tobytes(), name
        else:
            assert value == other, name


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> ShardDataset:
    root = write_shard_folder(tmp_path_factory.mktemp("loader"), {"mini_train": 40}, seed=5)
    return ShardDataset(root, "mini_train")


@pytest.mark.parametrize("caps", [(32, 128), (2, 3), (1, 1)])
def test_collate_equals_the_reference_bit_for_bit(
    dataset: ShardDataset, caps: tuple[int, int]
) -> None:
    samples = dataset.samples
    for start, size in ((0, 1), (0, 8), (5, 13), (0, len(samples))):
        chunk = samples[start : start + size]
        got = collate(chunk, dataset.lane_segment_points, *caps)
        assert_same(got, reference_collate(chunk, dataset.lane_segment_points, *caps))
    # the caps really cut something, so the -1 remapping of labels and predecessors ran
    small = collate(samples, dataset.lane_segment_points, 2, 3)
    assert small.lane_mask.shape[1] == 3 and (small.lane_label == -1).any()


@pytest.mark.parametrize("shuffle", [False, True])
def test_make_loader_gives_the_same_batches_with_and_without_workers(
    dataset: ShardDataset, shuffle: bool
) -> None:
    inline = list(make_loader(dataset, 6, workers=0, shuffle=shuffle, seed=3))
    forked = list(make_loader(dataset, 6, workers=2, shuffle=shuffle, seed=3, prefetch_factor=1))
    assert len(inline) == len(forked) == math.ceil(len(dataset) / 6)
    for a, b in zip(inline, forked, strict=True):
        assert_same(a, b)
    ids = [i for batch in inline for i in batch.sample_id]
    assert sorted(ids) == sorted(str(s["sample_id"]) for s in dataset.samples)
    order = [str(s["sample_id"]) for s in dataset.samples]
    assert (ids == order) is (not shuffle)
    if not shuffle:
        assert_same(inline[1], dataset.collate(dataset.samples[6:12]))


def test_make_loader_refuses_bad_options(dataset: ShardDataset) -> None:
    with pytest.raises(ConfigError, match="batch_size"):
        make_loader(dataset, 0)
    with pytest.raises(ConfigError, match="workers"):
        make_loader(dataset, 4, workers=-1)
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="pin_memory needs CUDA"):
            make_loader(dataset, 4, pin_memory=True)


def test_the_agent_and_lane_caps_have_one_source() -> None:
    import inspect

    from trajbench.harness import options as training
    from trajbench.harness.sweep import baseline_eval

    caps = (schema.MAX_AGENTS, schema.MAX_LANES)
    assert caps == (32, 128)  # the documented defaults (README, paper setup)
    assert (training.MAX_AGENTS, training.MAX_LANES) == caps
    options = training.TrainingOptions()
    assert (options.max_agents, options.max_lanes) == caps
    for function in (ShardDataset.__init__, collate, baseline_eval.evaluate_predictor):
        params = inspect.signature(function).parameters
        assert (params["max_agents"].default, params["max_lanes"].default) == caps, function
