"""The fast training paths equal the code they replaced, to float round-off.

``InteractionModule.forward`` computes only the target's row (trailing padding dropped,
one query row in the last layer, dropout noise drawn at the reference's shapes); the
reference is ``forward_reference`` (the HF model on every packed token, the code before
the speed change). ``LaneAwareModule`` scans only the first ``max valid_count`` packed
lanes with a sequential CPU recurrence; its reference (``set_reference_path(True)``)
scans every lane slot with mambapy's parallel scan. Same weights, same seeded
generator: outputs, losses and gradients agree to float round-off (max abs diff
<= 1e-5), in training with dropout on, with it off, and in eval; the generator ends in
the same state.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest
import torch
from test_trajllm import make_batch
from torch import nn

from trajbench.data import Batch
from trajllm import TrajLLM, build_model, preset
from trajllm.lane import linear_recurrence
from trajllm.llm import LoRASlices, pack_order
from trajllm.target_forward import used_length

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TOLERANCE = 1e-5
GPT2_SMALL = dict(
    backbone="random-gpt2", random_gpt2_layers=2, random_gpt2_width=64, random_gpt2_heads=4
)


def _batch() -> Batch:
    """make_batch with a sample that has no lanes, one that has a single agent and one
    with a padded lane between valid ones (the last lane slot is padding everywhere)."""
    batch = make_batch(b=4, n=5, lanes=7)
    lane_mask = batch.lane_mask.clone()
    lane_mask[1] = False
    lane_mask[3, 2] = False
    agent_mask = batch.agent_mask.clone()
    agent_mask[2, 1:] = False
    return dataclasses.replace(batch, lane_mask=lane_mask, agent_mask=agent_mask)


def _model(**overrides: Any) -> TrajLLM:
    """A tiny model whose LoRA B matrices are non-zero (at init B = 0, so A gets no
    gradient and the adapter would not be exercised)."""
    model = build_model(preset("tiny", **overrides))
    generator = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, LoRASlices):
                for b in module.lora_B:
                    b.copy_(torch.randn(b.shape, generator=generator) * 0.1)
    return model


def _step(
    model: TrajLLM, batch: Batch, reference: bool, seed: int, lane_reference: bool | None = None
) -> dict[str, Any]:
    """Forward, loss and backward from a seeded generator; what they produced.
    ``reference``: both reference paths (``lane_reference``, if given, for the lanes)."""
    if model.interaction is not None:
        model.interaction.use_reference_path = reference
    if model.lane is not None:
        model.lane.set_reference_path(reference if lane_reference is None else lane_reference)
    model.zero_grad(set_to_none=True)
    torch.manual_seed(seed)
    output = model(batch)
    losses = model.loss(batch, output)
    losses["total"].backward()
    tensors = {
        "loc": output.loc,
        "scale": output.scale,
        "mode_logits": output.mode_logits,
        **{f"loss.{k}": v for k, v in losses.items()},
    }
    if output.lane_logits is not None:
        tensors["lane_logits"] = output.lane_logits
    return {
        "tensors": {k: v.detach().clone() for k, v in tensors.items()},
        "grads": {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None},
        "rng": torch.get_rng_state(),
    }


def _max_diff(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    assert set(a) == set(b)
    return max(float((a[k] - b[k]).abs().max()) for k in a)


def _assert_equivalent(model: TrajLLM, batch: Batch, seed: int = 3) -> dict[str, Any]:
    reference = _step(model, batch, reference=True, seed=seed)
    fast = _step(model, batch, reference=False, seed=seed)
    assert _max_diff(fast["tensors"], reference["tensors"]) <= TOLERANCE
    assert len(reference["grads"]) > 0
    assert _max_diff(fast["grads"], reference["grads"]) <= TOLERANCE
    assert torch.equal(fast["rng"], reference["rng"])  # same draws, same stream after
    return fast


@pytest.mark.parametrize("overrides", [{}, GPT2_SMALL], ids=["minilm", "gpt2"])
def test_training_step_with_dropout_equals_reference(overrides: dict[str, Any]) -> None:
    model = _model(backbone_dropout=0.1, **overrides).train()
    batch = _batch()
    fast = _assert_equivalent(model, batch)
    lora_grads = [g for n, g in fast["grads"].items() if "lora_A" in n]
    assert lora_grads and all(float(g.abs().max()) > 0 for g in lora_grads)
    # the dropout is live: another seed draws other masks and moves the outputs
    other = _step(model, batch, reference=False, seed=4)
    assert _max_diff(other["tensors"], fast["tensors"]) > 1e-3


@pytest.mark.parametrize(
    "overrides",
    [{}, {"variant": "no_lora"}, {"variant": "no_lane"}, GPT2_SMALL],
    ids=["minilm", "minilm-no-lora", "minilm-no-lane", "gpt2"],
)
def test_eval_and_dropout_free_training_equal_reference(overrides: dict[str, Any]) -> None:
    model = _model(backbone_dropout=0.0, **overrides).train()
    batch = _batch()
    _assert_equivalent(model, batch)
    model.eval()
    _assert_equivalent(model, batch)


def test_trailing_padding_is_dropped_and_the_target_row_is_found() -> None:
    """The test batches do exercise the trimming: n < T, and n covers every valid token."""
    batch = _batch()
    order, packed = pack_order(batch.agent_mask, batch.lane_mask)
    target_pos = (order == 0).to(torch.int64).argmax(1)
    n = used_length(packed, target_pos)
    assert n < packed.shape[1]
    assert not packed[:, n:].any()
    assert torch.equal(target_pos, packed.sum(1) - 1)  # the target is the last valid token


def test_interaction_state_equals_reference_row_on_padded_junk() -> None:
    """Extra padded slots holding junk: the fast row still equals the reference's row 0."""
    from test_trajllm import pad_batch

    model = _model(backbone_dropout=0.0).eval()
    batch = pad_batch(_batch(), extra_agents=3, extra_lanes=4)
    assert model.interaction is not None
    with torch.no_grad():
        _, _, g = model.encode(batch)
        fast = model.interaction(g, batch.agent_mask, batch.lane_mask)
        reference = model.interaction.forward_reference(g, batch.agent_mask, batch.lane_mask)
    assert fast.shape == reference[:, 0].shape
    assert float((fast - reference[:, 0]).abs().max()) <= TOLERANCE


def test_active_lora_dropout_uses_the_reference_forward() -> None:
    """LoRA dropout draws inside the Q/K projections: the reference forward runs, bit for bit."""
    model = _model(lora_dropout=0.2).train()
    assert any(isinstance(m, nn.Dropout) for m in model.interaction.backbone.modules())  # type: ignore[union-attr]
    batch = _batch()
    reference = _step(model, batch, reference=True, seed=5, lane_reference=False)
    fast = _step(model, batch, reference=False, seed=5)
    for key, value in reference["tensors"].items():
        assert torch.equal(fast["tensors"][key], value)


def test_bf16_autocast_keeps_the_stream_and_bf16_round_off() -> None:
    """Under CPU bf16 autocast the noise is drawn in the dtype the reference multiplies:
    the generator ends in the same state and the losses agree to bf16 round-off."""
    model = _model(backbone_dropout=0.1).train()
    batch = _batch()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        reference = _step(model, batch, reference=True, seed=3)
        fast = _step(model, batch, reference=False, seed=3)
    assert torch.equal(fast["rng"], reference["rng"])
    for key in ("loss.total", "loss.reg", "loss.cls", "loss.lane"):
        a, b = fast["tensors"][key], reference["tensors"][key]
        assert float((a - b).abs()) <= 2e-2 * max(1.0, float(b.abs()))


@pytest.mark.parametrize(
    "overrides",
    [
        {"variant": "no_llm"},
        {"variant": "no_llm", "lane_scan": "per_step", "mamba_layers": 2},
        {"lane_scan": "shared", "mamba_layers": 2, "lane_checkpoint": False},
    ],
    ids=["concat", "per-step-checkpointed", "shared"],
)
def test_trimmed_sequential_lane_scan_equals_parallel_scan_of_every_slot(
    overrides: dict[str, Any],
) -> None:
    """Lane dropout on (its noise drawn at the untrimmed shape), two Mamba layers
    recomputed in backward, every scan mode: same outputs, gradients and stream."""
    model = _model(dropout=0.1, backbone_dropout=0.0, **overrides).train()
    batch = _batch()
    assert model.lane is not None
    assert int(batch.lane_mask.sum(1).max()) < batch.lane_mask.shape[1]  # trimming happens
    fast = _assert_equivalent(model, batch)
    assert all(float(g.abs().max()) > 0 for n, g in fast["grads"].items() if "lane." in n)
    other = _step(model, batch, reference=False, seed=4)  # the lane dropout is live
    assert _max_diff(other["tensors"], fast["tensors"]) > 1e-3
    model.eval()
    _assert_equivalent(model, batch)


def test_lanes_beyond_every_valid_one_do_not_matter() -> None:
    """Junk in extra padded lane slots: the trimmed scan never reads them."""
    from test_trajllm import pad_batch

    model = _model(dropout=0.0, backbone_dropout=0.0).eval()
    batch = _batch()
    with torch.no_grad():
        plain = model(batch)
        padded = model(pad_batch(batch, extra_agents=0, extra_lanes=5))
    lanes = batch.lane_mask.shape[1]
    assert plain.lane_logits is not None and padded.lane_logits is not None
    assert float((padded.lane_logits[..., :lanes] - plain.lane_logits).abs().max()) <= TOLERANCE
    assert bool((padded.lane_logits[..., lanes:] == -1e9).all())
    assert float((padded.loc - plain.loc).abs().max()) <= TOLERANCE


def test_a_batch_without_lanes_still_gives_every_lane_parameter_a_gradient() -> None:
    """n >= 1: the lane module stays in the graph (zero gradients, as the full scan gives),
    so AdamW updates the same parameters either way."""
    model = _model(dropout=0.0, backbone_dropout=0.0).train()
    batch = _batch()
    batch = dataclasses.replace(batch, lane_mask=torch.zeros_like(batch.lane_mask))
    fast = _assert_equivalent(model, batch)
    lane_grads = {n: g for n, g in fast["grads"].items() if n.startswith("lane.")}
    assert lane_grads and len(lane_grads) == len(
        [n for n, p in model.named_parameters() if n.startswith("lane.") and p.requires_grad]
    )


@pytest.mark.parametrize("steps", [1, 2, 5, 24])
def test_linear_recurrence_equals_mambapy_parallel_scan(steps: int) -> None:
    """h_t = a_t h_{t-1} + x_t, values and both gradients, in float64 (lengths that are
    and are not powers of 2)."""
    from mambapy.pscan import pscan

    g = torch.Generator().manual_seed(steps)
    a = torch.rand(3, steps, 4, 2, generator=g, dtype=torch.float64).requires_grad_()
    x = torch.randn(3, steps, 4, 2, generator=g, dtype=torch.float64).requires_grad_()
    weight = torch.randn(3, steps, 4, 2, generator=g, dtype=torch.float64)
    expected = pscan(a, x)
    got = linear_recurrence(a, x)
    assert float((got - expected).detach().abs().max()) <= 1e-12
    for ours, theirs in zip(
        torch.autograd.grad((got * weight).sum(), (a, x)),
        torch.autograd.grad((expected * weight).sum(), (a, x)),
        strict=True,
    ):
        assert float((ours - theirs).abs().max()) <= 1e-12
    manual = x.detach().clone()
    for t in range(1, steps):
        manual[:, t] += a.detach()[:, t] * manual[:, t - 1]
    assert float((got.detach() - manual).abs().max()) <= 1e-12


def test_masked_gru_shortcuts_equal_the_stepwise_select() -> None:
    """Rows never valid skipped, the select skipped at all-valid steps: the state is the
    stepwise ``where(valid, cell(x, h), h)`` over every row bit for bit, gradients to
    round-off; with no valid row at all the cell still gets a (zero) gradient."""
    from trajllm.encoder import MaskedGRU

    g = torch.Generator().manual_seed(0)
    gru = MaskedGRU(5, 8)
    x = torch.randn(9, 6, 5, generator=g)
    valid = torch.ones(9, 6, dtype=torch.bool)
    valid[2] = False  # a padded row
    valid[4, :3] = False  # a short past
    valid[5, 3] = False  # a gap
    valid[7:] = False

    def stepwise(x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        state = x.new_zeros(x.shape[0], 8)
        for step in range(x.shape[1]):
            state = torch.where(valid[:, step, None], gru.cell(x[:, step], state), state)
        return state

    for mask in (valid, torch.ones_like(valid), torch.zeros_like(valid)):
        weight = torch.randn(9, 8, generator=g)
        results = []
        for run in (stepwise, gru):
            gru.zero_grad(set_to_none=True)
            out = run(x, mask)
            (out * weight).sum().backward()
            results.append((out.detach(), [p.grad for p in gru.parameters()]))
        (ref, ref_grads), (fast, fast_grads) = results
        assert torch.equal(fast, ref)
        for a, b in zip(fast_grads, ref_grads, strict=True):
            assert a is not None and b is not None
            assert float((a - b).abs().max()) <= 1e-6
