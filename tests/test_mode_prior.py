"""The constant-velocity mode prior (trajllm.mode_prior): its path, its logit term, what it
trains, and that it is on in tiny only (off in small and paper) (tiny, seeded)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from test_trajllm import make_batch

from trajbench.baselines.physics import constant_velocity, history_kinematics
from trajbench.core.errors import ConfigError
from trajbench.interface.kinematics import DT_S, constant_velocity_path
from trajllm import build_model, preset
from trajllm.encoder import POSITION_SCALE
from trajllm.mode_prior import ConstantVelocityPrior
from trajllm.presets import base_preset

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_path_is_the_constant_velocity_baseline() -> None:
    """Same rule as trajbench.baselines.physics: last chord / dt, zero with one valid point."""
    g = torch.Generator().manual_seed(0)
    history = torch.randn(5, 5, 2, generator=g, dtype=torch.float64) * 4.0
    mask = torch.ones(5, 5, dtype=torch.bool)
    mask[1, :4] = False  # only the current point: stands still
    mask[2, 0] = False  # an older gap does not matter
    path = constant_velocity_path(history, mask, 12)
    expected = constant_velocity(history_kinematics(history.numpy(), mask.numpy()), 12)
    np.testing.assert_array_equal(path.numpy(), expected)
    torch.testing.assert_close(path[1], history[1, -1].expand(12, 2))


def test_logit_term_by_hand() -> None:
    """beta = 1 at init; a mode on the path gets 0, one shifted 10 m sideways gets -1."""
    history = torch.tensor([[[0.0, 0.0], [0.0, 1.0]]])  # 1 m per 0.5 s along +y
    mask = torch.ones(1, 2, dtype=torch.bool)
    t = DT_S * torch.arange(1, 13, dtype=torch.float32)
    on_path = torch.stack([torch.zeros(12), 1.0 + 2.0 * t], -1)
    loc = torch.stack([on_path, on_path + torch.tensor([POSITION_SCALE, 0.0])])[None]
    prior = ConstantVelocityPrior()
    assert math.isclose(float(prior.beta.detach()), 1.0, rel_tol=1e-6)
    torch.testing.assert_close(prior(loc, history, mask), torch.tensor([[0.0, -1.0]]))


def test_prior_trains_beta_and_never_the_locations() -> None:
    history = torch.randn(3, 5, 2)
    mask = torch.ones(3, 5, dtype=torch.bool)
    loc = torch.randn(3, 4, 12, 2, requires_grad=True)
    prior = ConstantVelocityPrior()
    prior(loc * 1.0, history, mask).sum().backward()
    assert loc.grad is None
    assert prior.raw_beta.grad is not None and float(prior.raw_beta.grad) != 0.0


def test_model_with_the_prior_trains_and_keeps_its_initial_weights() -> None:
    """Off (no parameter); on, the other weights start identical and the logits differ by
    exactly the prior's term."""
    batch = make_batch()
    plain = build_model(preset("tiny", mode_prior="none", trajectory_anchor="none"))
    with_prior = build_model(
        preset("tiny", mode_prior="constant_velocity", trajectory_anchor="none")
    )
    assert plain.mode_prior is None
    assert not any("mode_prior" in name for name, _ in plain.named_parameters())
    plain_state = plain.state_dict()
    for name, value in with_prior.state_dict().items():
        if name != "mode_prior.raw_beta":
            torch.testing.assert_close(value, plain_state[name], rtol=0, atol=0)
    plain.eval()
    with_prior.eval()
    out_plain, out_prior = plain(batch), with_prior(batch)
    assert with_prior.mode_prior is not None
    term = with_prior.mode_prior(out_prior.loc, batch.target_history, batch.target_history_mask)
    torch.testing.assert_close(out_prior.mode_logits, out_plain.mode_logits + term)
    with_prior.train()
    losses = with_prior.loss(batch)
    losses["total"].backward()
    assert with_prior.mode_prior.raw_beta.grad is not None


@pytest.mark.parametrize(
    ("name", "expected"),
    [("tiny", "constant_velocity"), ("small", "none"), ("paper", "none")],
)
def test_on_in_tiny_off_in_small_and_paper_and_validated(name: str, expected: str) -> None:
    """tiny turns it on (measured, trajectory-anchor/decision.md); paper stays the paper;
    the base every run's identity is measured from never has it."""
    assert preset(name).mode_prior == expected
    assert base_preset(name).mode_prior == "none"
    with pytest.raises(ConfigError, match="mode_prior"):
        preset(name, mode_prior="kalman")
