"""``trajllm.encoder.masked_attention`` equals torch's ``key_padding_mask`` attention bit
for bit, and its cross-attention never runs torch's key-padding check (which imports
sympy).

The reference is ``nn.MultiheadAttention(query, keys, keys, key_padding_mask=~mask)``
with the same dummy key for a sample without valid keys and its rows zeroed: outputs,
gradients and the generator state are compared with ``torch.equal``, in eval and in
training with attention dropout.
"""

from __future__ import annotations

import pytest
import torch
from fresh_interpreter import run_script
from torch import nn

from trajllm.encoder import masked_attention

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _reference(
    attention: nn.MultiheadAttention, query: torch.Tensor, keys: torch.Tensor, mask: torch.Tensor
) -> torch.Tensor:
    has_key = mask.any(-1)
    safe = mask.clone()
    safe[:, 0] |= ~has_key
    out, _ = attention(query, keys, keys, key_padding_mask=~safe, need_weights=False)
    return out * has_key[:, None, None].to(out.dtype)


def _case() -> tuple[nn.MultiheadAttention, torch.Tensor, torch.Tensor, torch.Tensor]:
    torch.manual_seed(0)
    attention = nn.MultiheadAttention(16, 4, dropout=0.1, batch_first=True)
    generator = torch.Generator().manual_seed(1)
    query = torch.randn(3, 5, 16, generator=generator, requires_grad=True)
    keys = torch.randn(3, 7, 16, generator=generator, requires_grad=True)
    mask = torch.ones(3, 7, dtype=torch.bool)
    mask[0, 4:] = False
    mask[1, :] = False  # no valid key: zero rows
    return attention, query, keys, mask


@pytest.mark.parametrize("training", [False, True], ids=["eval", "train"])
@pytest.mark.parametrize("self_attention", [False, True], ids=["cross", "self"])
def test_equals_key_padding_attention_bit_for_bit(training: bool, self_attention: bool) -> None:
    attention, query, keys, mask = _case()
    if self_attention:
        keys, mask = query, mask[:, :5]
    attention.train(training)
    results = []
    for run in (masked_attention, _reference):
        for tensor in (attention.in_proj_weight, query, keys):
            tensor.grad = None
        torch.manual_seed(5)
        out = run(attention, query, keys, mask)
        out.square().sum().backward()
        assert query.grad is not None and attention.in_proj_weight.grad is not None
        results.append(
            (out.detach(), query.grad, attention.in_proj_weight.grad, torch.get_rng_state())
        )
    for ours, theirs in zip(*results, strict=True):
        assert torch.equal(ours, theirs)
    assert bool((results[0][0][1] == 0).all()), "a sample without keys gets zeros"


def test_cross_attention_does_not_import_sympy() -> None:
    script = (
        "import sys, torch\n"
        "from torch import nn\n"
        "from trajllm.encoder import masked_attention\n"
        "attention = nn.MultiheadAttention(8, 2, batch_first=True)\n"
        "mask = torch.tensor([[True, False, True]])\n"
        "masked_attention(attention, torch.randn(1, 2, 8), torch.randn(1, 3, 8), mask)\n"
        "print('sympy' in sys.modules)\n"
    )
    done = run_script(script)
    assert done.stdout.strip() == "False", done.stdout + done.stderr
