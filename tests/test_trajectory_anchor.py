"""The constant-velocity trajectory anchor (option ``trajectory_anchor``): the locations
are residuals on the target's constant-velocity extrapolation, it adds no parameter, it
trains, and it is on in tiny only (off in small and paper) (tiny, seeded)."""

from __future__ import annotations

import pytest
import torch
from test_trajllm import make_batch

from trajbench.core.errors import ConfigError
from trajbench.interface.kinematics import constant_velocity_path
from trajllm import build_model, preset
from trajllm.config import TrajLLMConfig
from trajllm.presets import base_preset

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_locations_are_the_plain_ones_plus_the_path() -> None:
    """Same weights (no parameter added), eval mode: loc differs by exactly c; the scales
    and (without the mode prior) the logits do not change."""
    batch = make_batch()
    plain = build_model(preset("tiny", mode_prior="none", trajectory_anchor="none")).eval()
    anchored = build_model(
        preset("tiny", mode_prior="none", trajectory_anchor="constant_velocity")
    ).eval()
    assert plain.state_dict().keys() == anchored.state_dict().keys()
    out_plain, out_anchored = plain(batch), anchored(batch)
    path = constant_velocity_path(batch.target_history, batch.target_history_mask, 12)
    assert float(path.abs().max()) > 1.0  # the test batch moves: the check is not vacuous
    torch.testing.assert_close(out_anchored.loc, out_plain.loc + path[:, None])
    torch.testing.assert_close(out_anchored.scale, out_plain.scale, rtol=0, atol=0)
    torch.testing.assert_close(out_anchored.mode_logits, out_plain.mode_logits, rtol=0, atol=0)


def test_with_the_mode_prior_the_distance_is_the_residual() -> None:
    """The prior's d_k is measured on the anchored locations, so it is the residual's size."""
    batch = make_batch()
    both = build_model(
        preset("tiny", trajectory_anchor="constant_velocity", mode_prior="constant_velocity")
    ).eval()
    out = both(batch)
    assert both.mode_prior is not None
    without = build_model(
        preset("tiny", trajectory_anchor="constant_velocity", mode_prior="none")
    ).eval()
    expected = without(batch).mode_logits + both.mode_prior(
        out.loc, batch.target_history, batch.target_history_mask
    )
    torch.testing.assert_close(out.mode_logits, expected)


def test_anchored_model_trains() -> None:
    """Every location parameter gets a gradient and a few steps lower the loss."""
    torch.manual_seed(0)
    batch = make_batch()
    model = build_model(
        preset("tiny", trajectory_anchor="constant_velocity", mode_prior="none")
    ).train()
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(15):
        optimiser.zero_grad()
        total = model.loss(batch)["total"]
        total.backward()
        optimiser.step()
        losses.append(float(total.detach()))
    grad = model.decoder.loc_head.net[-1].weight.grad
    assert grad is not None and float(grad.abs().sum()) > 0.0
    assert losses[-1] < losses[0]


@pytest.mark.parametrize(
    ("name", "expected"),
    [("tiny", "constant_velocity"), ("small", "none"), ("paper", "none")],
)
def test_on_in_tiny_off_in_small_and_paper_and_validated(name: str, expected: str) -> None:
    assert preset(name).trajectory_anchor == expected
    assert base_preset(name).trajectory_anchor == "none"
    with pytest.raises(ConfigError, match="trajectory_anchor must be one of"):
        preset(name, trajectory_anchor="kalman")


def test_stored_config_without_the_field_is_unanchored() -> None:
    stored = preset("tiny").to_dict()
    stored.pop("trajectory_anchor")
    assert TrajLLMConfig.from_dict(stored).trajectory_anchor == "none"
