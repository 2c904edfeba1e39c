"""Batches: :func:`trajbench.data.collate` equals the per-sample reference bit for bit, and
:func:`trajbench.data.make_loader` gives the same batches with and without workers."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
import torch
from shard_fixtures import write_shard_folder

from trajbench import schema
from trajbench.core.errors import ConfigError
from trajbench.data import Batch, ShardDataset, collate, make_loader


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


def _hand_sample(template: dict[str, Any]) -> dict[str, Any]:
    """A sample with 3 neighbours and 4 lanes whose values are known by construction:
    neighbour j's history is all (j + 1), lane l's points all (10 + l), lane l's
    predecessor is l - 1 (lane 0 has none), and the future's lane labels are 0..3."""
    h, f = schema.HISTORY_STEPS, schema.FUTURE_STEPS
    p = len(template["lane_points"][0])
    sample = dict(template)
    sample.update(
        target_history=np.full((h, 2), -1.0, np.float32),
        target_history_mask=np.ones(h, bool),
        target_type=0,
        neighbor_count=3,
        neighbor_history=np.stack([np.full((h, 2), j + 1.0, np.float32) for j in range(3)]),
        neighbor_history_mask=np.ones((3, h), bool),
        neighbor_type=np.array([1, 2, 0]),
        lane_count=4,
        lane_points=np.stack([np.full((p, 2), 10.0 + i, np.float32) for i in range(4)]),
        lane_point_mask=np.ones((4, p), bool),
        lane_is_connector=np.array([0.0, 1.0, 0.0, 1.0], np.float32),
        lane_has_predecessor=np.array([0.0, 1.0, 1.0, 1.0], np.float32),
        lane_predecessor=np.array([-1, 0, 1, 2]),
        target_future=np.arange(2 * f, dtype=np.float32).reshape(f, 2),
        target_future_mask=np.ones(f, bool),
        lane_label=np.array([min(t // 3, 3) for t in range(f)]),
        origin_x=100.0,
        origin_y=-50.0,
        origin_yaw=0.25,
        rotation=1.0,
    )
    return sample


def test_collate_by_hand_keeps_the_nearest_and_drops_cut_references(
    dataset: ShardDataset,
) -> None:
    sample = _hand_sample(dataset.samples[0])
    full = collate([sample], dataset.lane_segment_points, 32, 128)
    assert full.agent_history.shape[1] == 4 and full.lane_points.shape[1] == 4
    assert full.agent_history[0, :, 0, 0].tolist() == [-1.0, 1.0, 2.0, 3.0]
    assert full.agent_type[0].tolist() == [0, 1, 2, 0]
    assert full.lane_points[0, :, 0, 0].tolist() == [10.0, 11.0, 12.0, 13.0]
    assert full.lane_predecessor is not None and full.lane_predecessor[0].tolist() == [-1, 0, 1, 2]
    assert full.lane_label[0].tolist() == [min(t // 3, 3) for t in range(schema.FUTURE_STEPS)]
    assert full.heading is not None and float(full.heading[0]) == pytest.approx(1.25)
    assert full.origin[0].tolist() == [100.0, -50.0] and float(full.rotation[0]) == 1.0
    # caps of 2 agents and 2 lanes: the target and the first (nearest) neighbour, the
    # first two lanes; a label or predecessor pointing past the cut becomes -1
    cut = collate([sample], dataset.lane_segment_points, 2, 2)
    assert cut.agent_history[0, :, 0, 0].tolist() == [-1.0, 1.0]
    assert cut.lane_points[0, :, 0, 0].tolist() == [10.0, 11.0]
    assert cut.lane_predecessor is not None and cut.lane_predecessor[0].tolist() == [-1, 0]
    assert cut.lane_label[0].tolist() == [
        t // 3 if t < 6 else -1 for t in range(schema.FUTURE_STEPS)
    ]
    # a second sample with fewer agents and lanes is padded and masked
    short = dict(sample, neighbor_count=0, lane_count=1)
    both = collate([sample, short], dataset.lane_segment_points, 32, 128)
    assert both.agent_mask[1].tolist() == [True, False, False, False]
    assert both.lane_mask[1].tolist() == [True, False, False, False]
    assert both.lane_label[1].tolist() == [0, 0, 0] + [-1] * (schema.FUTURE_STEPS - 3)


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
