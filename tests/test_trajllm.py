"""Traj-LLM model: shapes, masks, LoRA behaviour, losses, determinism (tiny, seeded)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from trajbench.core.errors import ConfigError, WeightsUnavailableError
from trajbench.data import Batch
from trajbench.interface import Prediction, Predictor
from trajllm import (
    VARIANTS,
    TrajLLMConfig,
    backbone_label,
    build_model,
    count_trainable_parameters,
    preset,
)
from trajllm.llm import LoRASlices, add_qk_lora, load_backbone, pack_order
from trajllm.losses import lane_loss, regression_and_classification, winner_modes


def make_batch(b: int = 3, n: int = 4, lanes: int = 6, points: int = 5, seed: int = 0) -> Batch:
    """A random but plausible batch: target at index 0, the last agent and lane padded."""
    g = torch.Generator().manual_seed(seed)
    history = torch.randn(b, n, 5, 2, generator=g).cumsum(2)
    history = history - history[:, :1, -1:]  # target's current position at the origin
    history_mask = torch.ones(b, n, 5, dtype=torch.bool)
    history_mask[:, 1:, :2] = False  # neighbours with a short past
    history_mask[:, -1] = False  # one padded agent
    lane_points = torch.randn(b, lanes, points, 2, generator=g).cumsum(2) * 2
    lane_point_mask = torch.ones(b, lanes, points, dtype=torch.bool)
    lane_point_mask[:, 0, -2:] = False  # a shorter segment
    lane_point_mask[:, -1] = False  # one padded lane
    future = torch.randn(b, 12, 2, generator=g).cumsum(1)
    future_mask = torch.ones(b, 12, dtype=torch.bool)
    future_mask[0, -3:] = False
    lane_label = torch.randint(0, lanes - 1, (b, 12), generator=g)
    lane_label[0, -3:] = -1
    history, lane_points, future = (
        history * history_mask[..., None],
        lane_points * lane_point_mask[..., None],
        future,
    )
    return Batch(
        agent_history=history,
        agent_history_mask=history_mask,
        agent_mask=history_mask.any(-1),
        agent_type=torch.randint(0, 3, (b, n), generator=g) * history_mask.any(-1),
        lane_points=lane_points,
        lane_point_mask=lane_point_mask,
        lane_mask=lane_point_mask.any(-1),
        lane_is_connector=(torch.rand(b, lanes, generator=g) > 0.5).float(),
        lane_has_predecessor=(torch.rand(b, lanes, generator=g) > 0.5).float(),
        future=future,
        future_mask=future_mask,
        lane_label=lane_label,
        origin=torch.zeros(b, 2, dtype=torch.float64),
        rotation=torch.zeros(b, dtype=torch.float64),
        sample_id=[f"s{i}" for i in range(b)],
        location=["test"] * b,
    )


def pad_batch(batch: Batch, extra_agents: int, extra_lanes: int, seed: int = 1) -> Batch:
    """The same scenes with extra padded agents / lanes whose slots hold random junk."""
    g = torch.Generator().manual_seed(seed)

    def grow(x: torch.Tensor, dim: int, extra: int, fill: str) -> torch.Tensor:
        shape = list(x.shape)
        shape[dim] = extra
        if fill == "junk":
            pad = torch.randn(*shape, generator=g).to(x.dtype) * 50
        else:
            pad = torch.zeros(*shape, dtype=x.dtype)
        return torch.cat([x, pad], dim)

    # junk in the already padded slots too: masked values must not matter
    history = batch.agent_history.clone()
    history[~batch.agent_history_mask] = 77.0
    lane_points = batch.lane_points.clone()
    lane_points[~batch.lane_point_mask] = -33.0
    return dataclasses.replace(
        batch,
        agent_history=grow(history, 1, extra_agents, "junk"),
        agent_history_mask=grow(batch.agent_history_mask, 1, extra_agents, "zero"),
        agent_mask=grow(batch.agent_mask, 1, extra_agents, "zero"),
        agent_type=grow(batch.agent_type, 1, extra_agents, "zero"),
        lane_points=grow(lane_points, 1, extra_lanes, "junk"),
        lane_point_mask=grow(batch.lane_point_mask, 1, extra_lanes, "zero"),
        lane_mask=grow(batch.lane_mask, 1, extra_lanes, "zero"),
        lane_is_connector=grow(batch.lane_is_connector, 1, extra_lanes, "junk"),
        lane_has_predecessor=grow(batch.lane_has_predecessor, 1, extra_lanes, "junk"),
    )


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def batch() -> Batch:
    return make_batch()


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("k", [5, 10])
def test_shapes_and_probabilities(variant: str, k: int, batch: Batch) -> None:
    config = preset("tiny", variant=variant, num_modes=k)
    assert config.top_c == (2 if k == 5 else 4)
    model = build_model(config).eval()
    out = model(batch)
    assert out.loc.shape == (3, k, 12, 2) and out.scale.shape == (3, k, 12, 2)
    assert out.mode_logits.shape == (3, k)
    assert bool((out.scale > 0).all())
    if variant == "no_lane":
        assert out.lane_logits is None
    else:
        assert out.lane_logits is not None and out.lane_logits.shape == (3, 12, 6)
    prediction = model.predict(batch, k)
    assert isinstance(prediction, Prediction) and isinstance(model, Predictor)
    assert prediction.trajectories.shape == (3, k, 12, 2)
    torch.testing.assert_close(prediction.probabilities.sum(-1), torch.ones(3))
    losses = model.loss(batch, out)
    assert set(losses) == {"total", "reg", "cls", "lane"}
    assert all(bool(torch.isfinite(v)) for v in losses.values())
    assert (float(losses["lane"]) == 0.0) == (variant == "no_lane")


@pytest.mark.parametrize("checkpointed", [True, False])
def test_per_step_lane_scan_trains(checkpointed: bool, batch: Batch) -> None:
    config = preset(
        "tiny", lane_scan="per_step", lane_checkpoint=checkpointed, num_modes=10, mamba_layers=2
    )  # two layers: a single one is never checkpointed
    model = build_model(config)
    out = model(batch)
    assert out.lane_logits is not None and out.lane_logits.shape == (3, 12, 6)
    assert out.candidate_index is not None and out.candidate_index.shape == (3, 12, 4)
    model.loss(batch, out)["total"].backward()
    assert model.lane is not None
    grads = [p.grad for p in model.lane.parameters()]
    assert all(g is not None and bool(torch.isfinite(g).all()) for g in grads)
    # the step embedding conditions the scores: steps differ
    assert float((out.lane_logits[:, 0] - out.lane_logits[:, -1]).detach().abs().max()) > 0


@pytest.mark.parametrize(
    "variant,scan",
    [("full", "concat"), ("full", "per_step"), ("full", "shared"), ("no_lane", "concat"),
     ("no_llm", "concat"), ("no_lora", "shared")],
)  # fmt: skip
def test_every_trainable_parameter_gets_a_gradient(variant: str, scan: str, batch: Batch) -> None:
    """No unused parameters: DDP runs without find_unused_parameters."""
    model = build_model(preset("tiny", variant=variant, lane_scan=scan)).train()
    model.loss(batch)["total"].backward()
    unused = [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]
    assert unused == []


def test_names_and_labels() -> None:
    assert build_model(preset("tiny", variant="no_llm")).name == "traj-llm w/o LLM"
    assert "pretrained" in backbone_label(preset("tiny")) and "minilm" in backbone_label(
        preset("tiny")
    )
    assert "NOT pretrained" in backbone_label(preset("tiny", backbone="random-gpt2"))
    assert "local: /x" in backbone_label(preset("paper", backbone_path="/x"))


def test_presets_and_config_errors() -> None:
    paper = preset("paper")
    assert (paper.hidden, paper.lora_rank, paper.mamba_layers) == (128, 64, 3)
    assert paper.backbone == "gpt2" and paper.backbone_layers is None
    # the optimizer and the budget are the training options', not the model config's
    assert not {"lr", "batch_size", "epochs", "weight_decay"} & set(paper.to_dict())
    with pytest.raises(ConfigError, match="unknown preset"):
        preset("huge")
    with pytest.raises(ConfigError, match="unknown Traj-LLM config keys"):
        preset("tiny", hiden=3)
    with pytest.raises(ConfigError, match="variant"):
        TrajLLMConfig(variant="no_mamba")
    with pytest.raises(ConfigError, match="divisible"):
        TrajLLMConfig(hidden=30, num_heads=4)
    assert TrajLLMConfig.from_dict(paper.to_dict()) == paper


def test_predict_fewer_modes_keeps_most_probable(batch: Batch) -> None:
    model = build_model(preset("tiny", num_modes=10))
    full = model.predict(batch)
    top = model.predict(batch, 5)
    assert top.trajectories.shape == (3, 5, 12, 2)
    torch.testing.assert_close(top.probabilities.sum(-1), torch.ones(3))
    best = full.probabilities.argmax(-1)
    torch.testing.assert_close(top.trajectories[:, 0], full.trajectories[torch.arange(3), best])
    with pytest.raises(ConfigError):
        model.predict(batch, 11)
    assert model.training, "predict restores the training mode"


@pytest.mark.parametrize("backbone", ["minilm", "random-gpt2"])
def test_lora_zero_init_equals_frozen_backbone(backbone: str) -> None:
    config = preset(
        "tiny", backbone=backbone, random_gpt2_layers=2, random_gpt2_width=64, random_gpt2_heads=4
    )
    torch.manual_seed(0)
    frozen = load_backbone(config).eval()
    adapted = load_backbone(config).eval()
    adapted.load_state_dict(frozen.state_dict())
    kind = "bert" if backbone == "minilm" else "gpt2"
    assert add_qk_lora(adapted, kind, rank=4, alpha=4.0, dropout=0.0) == 2
    width = frozen.config.hidden_size
    embeds = torch.randn(2, 7, width, generator=torch.Generator().manual_seed(3))
    mask = torch.ones(2, 7, dtype=torch.long)
    mask[1, 5:] = 0
    with torch.no_grad():
        a = frozen(inputs_embeds=embeds, attention_mask=mask).last_hidden_state
        b = adapted(inputs_embeds=embeds, attention_mask=mask).last_hidden_state
    torch.testing.assert_close(a, b)
    # with a non-zero B the output moves: the adapter is live
    for module in adapted.modules():
        if isinstance(module, LoRASlices):
            for p in module.lora_B:
                torch.nn.init.normal_(p, std=0.5)
    with torch.no_grad():
        c = adapted(inputs_embeds=embeds, attention_mask=mask).last_hidden_state
    assert float((a - c).abs().max()) > 1e-3


def test_gpt2_lora_touches_only_query_and_key() -> None:
    config = preset(
        "tiny",
        backbone="random-gpt2",
        backbone_layers=1,
        random_gpt2_layers=1,
        random_gpt2_width=32,
        random_gpt2_heads=4,
    )
    backbone = load_backbone(config)
    for p in backbone.parameters():
        p.requires_grad_(False)
    add_qk_lora(backbone, "gpt2", rank=4, alpha=8.0, dropout=0.0)
    adapter = backbone.h[0].attn.c_attn
    assert isinstance(adapter, LoRASlices)
    for p in adapter.lora_B:
        torch.nn.init.normal_(p)
    x = torch.randn(2, 5, 32)
    delta = adapter.delta(x)
    assert delta.shape == (2, 5, 96)
    assert float(delta[..., :32].detach().abs().sum()) > 0, "Query is adapted"
    assert float(delta[..., 32:64].detach().abs().sum()) > 0, "Key is adapted"
    assert bool((delta[..., 64:] == 0).all()), "the Value slice gets no update"
    # gradient of the Value output w.r.t. the LoRA factors is zero; Q/K gradients are not
    out = adapter(x)
    out[..., 64:].sum().backward()
    assert all(
        p.grad is None or bool((p.grad == 0).all()) for p in [*adapter.lora_A, *adapter.lora_B]
    )
    adapter.zero_grad()
    adapter(x)[..., :64].sum().backward()
    assert all(p.grad is not None and float(p.grad.abs().sum()) > 0 for p in adapter.lora_B)
    assert adapter.base.weight.grad is None


@pytest.mark.parametrize("variant", ["full", "no_lora"])
def test_backbone_frozen_only_lora_and_own_modules_train(variant: str) -> None:
    config = preset("tiny", variant=variant)
    model = build_model(config)
    assert model.interaction is not None
    trainable_backbone = [
        n for n, p in model.interaction.backbone.named_parameters() if p.requires_grad
    ]
    if variant == "no_lora":
        assert trainable_backbone == []
    else:
        assert trainable_backbone and all(".lora_" in n for n in trainable_backbone)
        width, layers, r = 384, 2, config.lora_rank
        lora = sum(p.numel() for n, p in model.named_parameters() if ".lora_" in n)
        assert lora == layers * 2 * (r * width + width * r)  # A and B on Q and K
    own = sum(
        p.numel() for n, p in model.named_parameters() if not n.startswith("interaction.backbone.")
    )
    lora_count = sum(p.numel() for n, p in model.named_parameters() if ".lora_" in n)
    assert count_trainable_parameters(model) == own + lora_count


def test_missing_gpt2_weights_raise_helpful_error(tmp_path) -> None:
    empty = tmp_path / "no-gpt2-here"
    empty.mkdir()
    for path in (empty, tmp_path / "missing"):
        with pytest.raises(WeightsUnavailableError) as info:
            build_model(preset("tiny", backbone="gpt2", backbone_path=str(path)))
        message = str(info.value)
        assert str(path) in message and "--backbone-path" in message and "config.json" in message
        assert "random-gpt2" in message  # the explicit alternative, never a silent fallback


def test_padding_and_masked_values_do_not_change_output(batch: Batch) -> None:
    for variant, scan in (("full", "concat"), ("no_llm", "per_step"), ("no_lora", "shared")):
        model = build_model(preset("tiny", variant=variant, lane_scan=scan)).eval()
        with torch.no_grad():
            a = model(batch)
            b = model(pad_batch(batch, extra_agents=3, extra_lanes=4))
        torch.testing.assert_close(a.loc, b.loc, atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(a.scale, b.scale, atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(a.mode_logits, b.mode_logits, atol=1e-4, rtol=1e-4)
        assert a.lane_logits is not None and b.lane_logits is not None
        valid = batch.lane_mask[:, None].expand_as(a.lane_logits)
        torch.testing.assert_close(
            a.lane_logits[valid], b.lane_logits[:, :, :6][valid], atol=1e-4, rtol=1e-4
        )


def test_pack_order_puts_target_last_among_valid_tokens() -> None:
    agent_mask = torch.tensor([[True, True, False]])
    lane_mask = torch.tensor([[True, False]])
    order, packed = pack_order(agent_mask, lane_mask)
    # tokens: 0 target, 1 neighbour, 2 padded agent, 3 lane, 4 padded lane
    assert order[0, :3].tolist() == [3, 1, 0]
    assert packed[0].tolist() == [True, True, True, False, False]


def test_no_lanes_gives_finite_outputs_and_gradients(batch: Batch) -> None:
    empty = dataclasses.replace(
        batch,
        lane_points=torch.zeros(3, 1, 5, 2),
        lane_point_mask=torch.zeros(3, 1, 5, dtype=torch.bool),
        lane_mask=torch.zeros(3, 1, dtype=torch.bool),
        lane_is_connector=torch.zeros(3, 1),
        lane_has_predecessor=torch.zeros(3, 1),
        lane_label=torch.full((3, 12), -1),
    )
    no_slots = dataclasses.replace(
        empty,
        lane_points=torch.zeros(3, 0, 5, 2),
        lane_point_mask=torch.zeros(3, 0, 5, dtype=torch.bool),
        lane_mask=torch.zeros(3, 0, dtype=torch.bool),
        lane_is_connector=torch.zeros(3, 0),
        lane_has_predecessor=torch.zeros(3, 0),
    )
    mixed = pad_batch(batch, 0, 0)
    mixed.lane_point_mask[1] = False
    mixed.lane_mask[1] = False
    mixed.lane_label[1] = -1
    model = build_model(preset("tiny"))
    for case in (empty, no_slots, mixed):
        model.zero_grad()
        out = model(case)
        assert bool(torch.isfinite(out.loc).all() and torch.isfinite(out.mode_logits).all())
        losses = model.loss(case, out)
        losses["total"].backward()
        assert bool(torch.isfinite(losses["total"]))
        grads = [p.grad for p in model.parameters() if p.grad is not None]
        assert grads and all(bool(torch.isfinite(g).all()) for g in grads)
    assert float(model.loss(empty)["lane"]) == 0.0


def test_losses_follow_their_definitions() -> None:
    future = torch.zeros(1, 12, 2)
    mask = torch.ones(1, 12, dtype=torch.bool)
    loc = torch.stack([torch.full((12, 2), 3.0), torch.full((12, 2), 0.5)])[
        None
    ]  # mode 1 is closer
    scale = torch.ones(1, 2, 12, 2)
    assert winner_modes(loc, future, mask).tolist() == [1]
    logits = torch.tensor([[0.0, 0.0]])
    reg, cls = regression_and_classification(loc, scale, logits, future, mask)
    expected = 2 * (torch.log(torch.tensor(2.0)) + 0.5)  # x and y: log(2b) + |d|/b
    torch.testing.assert_close(reg, expected)
    torch.testing.assert_close(cls, torch.log(torch.tensor(2.0)))
    # lane loss: sum over labelled steps of CE, -1 ignored, padded lanes excluded
    lane_logits = torch.zeros(1, 12, 3)
    lane_mask = torch.tensor([[True, True, False]])
    lane_logits[..., 2] = -1e9
    label = torch.full((1, 12), -1)
    label[0, :4] = 0
    torch.testing.assert_close(
        lane_loss(lane_logits, label, lane_mask), 4 * torch.log(torch.tensor(2.0))
    )
    assert float(lane_loss(lane_logits, torch.full((1, 12), -1), lane_mask)) == 0.0


def test_a_few_steps_reduce_the_loss(batch: Batch) -> None:
    """45 AdamW steps on one batch: total and regression loss fall well, the lane loss falls.

    Measured alone (a fresh process, one thread): reg is 0.69x its start after 15 steps,
    0.57x after 30 and 0.45x after 45 (total 0.19x). The earlier 15 steps passed only in
    the suite's order, not alone, so the test now has a margin that does not depend on it.
    """
    torch.manual_seed(0)
    model = build_model(preset("tiny"))
    optimiser = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=5e-3)
    model.eval()  # fixed latent (zeros) so the loss is comparable across steps
    with torch.no_grad():
        before = model.loss(batch)
    for _ in range(45):
        optimiser.zero_grad()
        model.loss(batch)["total"].backward()
        optimiser.step()
    with torch.no_grad():
        after = model.loss(batch)
    assert float(after["total"]) < 0.8 * float(before["total"]), (before, after)
    assert float(after["reg"]) < 0.6 * float(before["reg"]), (before, after)
    assert float(after["lane"]) < float(before["lane"]), (before, after)


def test_same_seed_same_model_and_output(batch: Batch) -> None:
    a = build_model(preset("tiny", seed=7)).eval()
    b = build_model(preset("tiny", seed=7)).eval()
    c = build_model(preset("tiny", seed=8)).eval()
    with torch.no_grad():
        out_a, out_b, out_c = a(batch), b(batch), c(batch)
    assert torch.equal(out_a.loc, out_b.loc) and torch.equal(out_a.mode_logits, out_b.mode_logits)
    assert not torch.allclose(out_a.loc, out_c.loc)
    torch.manual_seed(123)
    a.train()
    t1 = a(batch).loc
    torch.manual_seed(123)
    t2 = a(batch).loc
    assert torch.equal(t1, t2), "training-mode sampling is reproducible under a torch seed"


def test_batch_with_wrong_horizon_is_rejected(batch: Batch) -> None:
    model = build_model(preset("tiny", variant="no_llm"))
    short = dataclasses.replace(
        batch, future=batch.future[:, :6], future_mask=batch.future_mask[:, :6]
    )
    with pytest.raises(ConfigError, match="future"):
        model(short)
