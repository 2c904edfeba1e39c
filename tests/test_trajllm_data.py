"""Traj-LLM on real collated batches: the shard fixture -> ShardDataset -> model."""

from __future__ import annotations

import pytest
import torch
from shard_fixtures import write_shard_folder

from trajbench.data import ShardDataset
from trajllm import build_model, preset

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> ShardDataset:
    root = write_shard_folder(
        tmp_path_factory.mktemp("shards"), {"mini_train": 16}, with_maps=False
    )
    return ShardDataset(root, "mini_train", max_agents=8, max_lanes=32)


def best_ade(trajectories: torch.Tensor, future: torch.Tensor, mask: torch.Tensor) -> float:
    error = torch.linalg.vector_norm(trajectories - future[:, None], dim=-1)  # [B, K, F]
    ade = (error * mask[:, None]).sum(-1) / mask.sum(-1).clamp(min=1)[:, None]
    return float(ade.min(dim=1).values.mean())


def test_training_on_fixture_shards_learns(dataset: ShardDataset) -> None:
    batch = dataset.collate(dataset.samples)
    assert batch.lane_label.max() >= 0, "the fixture labels lanes"
    model = build_model(preset("tiny", seed=0))
    before_pred = model.predict(batch)
    before = best_ade(before_pred.trajectories, batch.future, batch.future_mask)
    optimiser = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=5e-3)
    torch.manual_seed(0)
    first = last = None
    for _ in range(25):
        optimiser.zero_grad()
        losses = model.loss(batch)
        losses["total"].backward()
        optimiser.step()
        last = {k: float(v.detach()) for k, v in losses.items()}
        first = first or last
    assert first is not None and last is not None
    after_pred = model.predict(batch)
    after = best_ade(after_pred.trajectories, batch.future, batch.future_mask)
    assert after < 0.5 * before, (before, after)
    assert last["lane"] < first["lane"] and last["reg"] < first["reg"], (first, last)
    # the lane module's top segment moves toward the labelled one
    model.eval()
    with torch.no_grad():
        out = model(batch)
    assert out.lane_logits is not None
    labelled = batch.lane_label >= 0
    accuracy = float((out.lane_logits.argmax(-1) == batch.lane_label)[labelled].float().mean())
    assert accuracy > 0.15, accuracy  # chance is about 1 / 28
