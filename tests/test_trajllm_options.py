"""Traj-LLM model options: decoder units, backbone dropout, mode-probability targets (tiny, seeded)."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from test_trajllm import make_batch
from torch import nn

from trajbench.core.errors import ConfigError
from trajllm import TrajLLM, TrajLLMConfig, build_model, preset
from trajllm.decoder import LaplaceDecoder
from trajllm.encoder import POSITION_SCALE
from trajllm.losses import mode_ade, regression_and_classification, soft_mode_targets

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _decoder(seed: int = 0, **overrides: object) -> LaplaceDecoder:
    config = preset("tiny", variant="no_lane", **overrides)
    torch.manual_seed(seed)
    return LaplaceDecoder(config)


def _inputs(b: int = 2, d: int = 32) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(3)
    return torch.randn(b, d, generator=g), torch.randn(b, d, generator=g)


def test_decoder_outputs_are_metres_of_a_known_bias() -> None:
    """Zero last layers plus a known bias: loc_t = S * (t + 1) * bias, scale = S * 1.001."""
    decoder = _decoder().eval()
    steps = decoder.future_steps
    bias = torch.tensor([0.3, -0.2]).repeat(steps)
    for head, value in ((decoder.loc_head, bias), (decoder.scale_head, torch.zeros(2 * steps))):
        last = head.net[-1]
        assert isinstance(last, nn.Linear)
        with torch.no_grad():
            last.weight.zero_()
            last.bias.copy_(value)
    loc, scale, _ = decoder(*_inputs())
    s = POSITION_SCALE
    t = torch.arange(1, steps + 1, dtype=torch.float32)[:, None]
    expected = s * t * torch.tensor([0.3, -0.2])
    torch.testing.assert_close(loc, expected.expand_as(loc))
    torch.testing.assert_close(scale, torch.full_like(scale, s * (1.0 + 1e-3)))


def test_the_location_head_starts_at_one_over_the_output_scale() -> None:
    """nn.Linear draws its weights from U(-1/sqrt(fan_in), 1/sqrt(fan_in)); the last
    location layer is that draw divided by S, so the initial prediction in metres is
    what a head emitting metres directly would give."""
    last = _decoder(seed=0).loc_head.net[-1]
    assert isinstance(last, nn.Linear)
    bound = 1.0 / math.sqrt(last.in_features) / POSITION_SCALE
    largest = float(last.weight.abs().max())
    assert 0.9 * bound < largest <= bound
    assert float(last.bias.abs().max()) <= bound


def _backbone_dropouts(model: TrajLLM) -> list[float]:
    assert model.interaction is not None
    return [m.p for m in model.interaction.backbone.modules() if isinstance(m, nn.Dropout)]


def test_backbone_dropout_comes_from_the_config() -> None:
    follow = dataclasses.replace(preset("tiny"), backbone_dropout=None)  # None -> dropout 0
    tiny = build_model(follow)
    probabilities = _backbone_dropouts(tiny)
    assert probabilities and set(probabilities) == {0.0}
    hf = tiny.interaction.backbone.config  # type: ignore[union-attr]
    assert hf.hidden_dropout_prob == 0.0 and hf.attention_probs_dropout_prob == 0.0
    assert set(_backbone_dropouts(build_model(preset("tiny", backbone_dropout=0.3)))) == {0.3}
    assert set(_backbone_dropouts(build_model(dataclasses.replace(follow, dropout=0.2)))) == {0.2}


def test_train_mode_is_deterministic_without_latent_and_dropout() -> None:
    batch = make_batch()
    model = build_model(preset("tiny", latent_dim=0, backbone_dropout=0.0)).train()
    with torch.no_grad():
        first, second = model(batch), model(batch)
    assert torch.equal(first.loc, second.loc) and torch.equal(first.mode_logits, second.mode_logits)
    noisy = build_model(preset("tiny", latent_dim=0, backbone_dropout=0.1)).train()
    with torch.no_grad():
        assert not torch.equal(noisy(batch).loc, noisy(batch).loc), "backbone dropout is on"


def test_soft_target_loss_matches_a_hand_computed_case() -> None:
    future = torch.zeros(1, 12, 2)
    mask = torch.ones(1, 12, dtype=torch.bool)
    mask[0, -2:] = False  # masked steps do not count, whatever their error
    loc = torch.zeros(1, 2, 12, 2)
    loc[0, 0, :, 0] = 3.0  # mode 0: 3 m off at every step -> ADE 3
    loc[0, 1, :, 1] = 1.0  # mode 1: 1 m off -> ADE 1
    loc[0, :, -2:] = 100.0
    scale = torch.ones(1, 2, 12, 2)
    logits = torch.tensor([[0.0, math.log(3.0)]])  # pi = (1/4, 3/4)
    torch.testing.assert_close(mode_ade(loc, future, mask), torch.tensor([[3.0, 1.0]]))
    temperature = 2.0
    q0 = math.exp(-1.5) / (math.exp(-1.5) + math.exp(-0.5))
    expected = -(q0 * math.log(0.25) + (1 - q0) * math.log(0.75))
    _, cls = regression_and_classification(loc, scale, logits, future, mask, "soft", temperature)
    torch.testing.assert_close(cls, torch.tensor(expected))
    _, winner = regression_and_classification(loc, scale, logits, future, mask, "winner")
    torch.testing.assert_close(winner, torch.tensor(-math.log(0.75)))
    # T -> 0 is the winner target; equal errors share the target equally
    sharp = soft_mode_targets(loc, future, mask, 1e-3)
    torch.testing.assert_close(sharp, torch.tensor([[0.0, 1.0]]))
    tied = soft_mode_targets(torch.zeros(1, 3, 12, 2), future, mask, 1.0)
    torch.testing.assert_close(tied, torch.full((1, 3), 1 / 3))


@pytest.mark.parametrize("detached", [False, True])
def test_detached_mode_head_sends_no_gradient_to_mode_features(detached: bool) -> None:
    decoder = _decoder(True, detach_mode_head=detached).train()
    g, s = _inputs()
    g.requires_grad_(True)
    _, _, logits = decoder(g, s)
    logits.logsumexp(-1).sum().backward()  # a loss of the probabilities alone
    mode_grads = [p.grad for p in decoder.mode_mlp.parameters()]
    head_grads = [p.grad for p in decoder.prob_head.parameters()]
    assert all(grad is not None and bool(grad.abs().sum() > 0) for grad in head_grads)
    if detached:
        assert all(grad is None for grad in mode_grads) and g.grad is None
    else:
        assert all(grad is not None for grad in mode_grads) and g.grad is not None


def test_every_option_trains_a_step_and_its_config_rebuilds() -> None:
    batch = make_batch()
    config = preset(
        "tiny", mode_target="soft", mode_temperature=0.5, detach_mode_head=True, latent_dim=0
    )
    model = build_model(config).train()
    losses = model.loss(batch)
    losses["total"].backward()
    assert all(bool(torch.isfinite(v)) for v in losses.values())
    unused = [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]
    assert unused == []
    stored = config.to_dict()
    assert TrajLLMConfig.from_dict(stored) == config


def test_option_errors() -> None:
    with pytest.raises(ConfigError, match="mode_target"):
        preset("tiny", mode_target="hard")
    with pytest.raises(ConfigError, match="mode_temperature"):
        preset("tiny", mode_temperature=0.0)
    with pytest.raises(ConfigError, match="backbone_dropout"):
        preset("tiny", backbone_dropout=1.0)


@pytest.mark.parametrize("name", ["tiny", "small", "paper"])
def test_preset_defaults_of_the_fixes(name: str) -> None:
    """Chosen by measurement (docs/decisions/003-model-fixes.md): backbone dropout 0.1 everywhere (tiny says so explicitly, the others follow
    their dropout 0.1); the paper's winner cross-entropy kept; no detached head."""
    config = preset(name)
    assert config.backbone_dropout == (0.1 if name == "tiny" else None)
    assert config.effective_backbone_dropout == 0.1
    assert (config.mode_target, config.detach_mode_head) == ("winner", False)
