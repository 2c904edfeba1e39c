"""The LSTM baseline with the constant-velocity trajectory anchor (model ``lstm_cv``): the
same network, its positions moved by the target's constant-velocity path; built and
rebuilt through the model registry (tiny, seeded)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_trajllm import make_batch

from trajbench.baselines.learned import build_learned_baseline
from trajbench.baselines.physics import constant_velocity, history_kinematics
from trajbench.harness.experiment.models import _factory
from trajbench.interface.kinematics import constant_velocity_path

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _pair() -> tuple[torch.nn.Module, torch.nn.Module]:
    torch.manual_seed(0)
    plain = build_learned_baseline(k=5, hidden=16)
    torch.manual_seed(0)
    anchored = build_learned_baseline(k=5, hidden=16, trajectory_anchor=True)
    return plain, anchored


def test_kinematics_path_is_the_numpy_baseline() -> None:
    """trajbench.interface.kinematics (torch) and trajbench.baselines.physics (numpy) are one rule."""
    g = torch.Generator().manual_seed(1)
    history = torch.randn(4, 5, 2, generator=g, dtype=torch.float64) * 3.0
    mask = torch.ones(4, 5, dtype=torch.bool)
    mask[0, 3] = False  # the previous point missing: stands still
    expected = constant_velocity(history_kinematics(history.numpy(), mask.numpy()), 12)
    np.testing.assert_array_equal(constant_velocity_path(history, mask, 12).numpy(), expected)


def test_anchored_positions_are_the_plain_ones_plus_the_path() -> None:
    batch = make_batch()
    plain, anchored = _pair()
    assert plain.state_dict().keys() == anchored.state_dict().keys()
    out_plain, out_anchored = plain(batch), anchored(batch)
    path = constant_velocity_path(
        batch.target_history.float(), batch.target_history_mask, plain.future_steps
    )
    assert float(path.abs().max()) > 1.0
    torch.testing.assert_close(
        out_anchored["trajectories"], out_plain["trajectories"] + path[:, None]
    )
    torch.testing.assert_close(out_anchored["logits"], out_plain["logits"], rtol=0, atol=0)
    losses = anchored.loss(batch)
    losses["total"].backward()
    assert anchored.step.weight.grad is not None


def test_registry_rebuilds_each_lstm_as_it_was_trained() -> None:
    """A stored ``lstm_cv`` config rebuilds anchored; an ``lstm`` config (which never had
    the key) rebuilds plain."""
    assert (
        _factory("lstm_cv")
        .rebuild({"k": 5, "hidden": 16, "trajectory_anchor": True})
        .trajectory_anchor
    )
    assert not _factory("lstm").rebuild({"k": 5, "hidden": 16}).trajectory_anchor
