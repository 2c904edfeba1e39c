"""Lane-aware probability learning (paper Section IV-C, Algorithm 1).

One Mamba layer, on a sequence X [M, S, D]:

    Q   = MambaBlock(IN(X))                      expansion E, state N, conv width d_conv
    Q~  = IN(Dropout(Q)) + X
    Q~' = ReLU(Q~ W0 + b0) W1 + b1               position-wise feed-forward (4 D)
    S   = IN(Dropout(Q~')) + Q~

``IN`` is instance normalisation of every token over its D features without affine
parameters (what ``nn.InstanceNorm1d`` computes when handed [M, S, D] with S read as
channels): it never mixes tokens, so padded lanes cannot leak into valid ones. The
Mamba block is :class:`mambapy.mamba.MambaBlock`; its selective scan

    dA_t = exp(delta_t A),   h_t = dA_t * h_{t-1} + (delta_t B_t) x_t,   y_t = h_t C_t + D x_t

runs, on CPU, as the plain sequential recurrence :func:`linear_recurrence` (S small
in-place steps with a hand-written backward; mambapy's Blelloch scan pads S to a power
of 2 and costs about 3x more on CPU at S = 24); on CUDA mambapy's parallel scan, or the
fused ``mamba_ssm`` kernel when importable. The two scans agree to float round-off.
:meth:`LaneAwareModule.set_scan_kernel` forces one (``mambapy`` / ``mamba_ssm``; the
tests compare them on the same weights). The scan is never traced by ``torch.compile``
(``--compile``): its S-step loop would specialise on S and recompile for every lane
count, so it runs eager between the compiled graphs. :func:`keep_scan_eager` marks it so
(``torch.compiler.disable``); ``compile_model`` calls it before compiling. It is not done
at import: ``torch.compiler.disable`` imports ``torch._dynamo``, seconds of CPU that
building or evaluating a model in eager mode never needs.

Sequence and step conditioning (design choice, see ``TrajLLMConfig.lane_scan``):

- ``concat`` (default, every preset): ``F_l = [s_target ; f~_l]`` (feature concatenation,
  width 2D), one Mamba sequence over the L lanes per sample, and the scoring MLP gives F
  logits per lane: ``p_{l,t} = softmax_l(MLP(S_l)_t)``. It reads Algorithm 1's shapes
  literally (input (B, L, D), no time axis) and is the only reading whose size matches
  the paper's Table III (w/o Lane removes 2.71M parameters; Mamba layers at width 2D
  hold about 2.9M, at width D about 0.75M).
- ``per_step``: for each future step t, ``X_t = [s_target + e_t, f~_1, ..., f~_L]``
  with a learned step embedding e_t; the scan is causal, so each lane token is read
  after the step-conditioned target token. Scores come from lane positions of S_t.
  F times the compute and memory of the others.
- ``shared``: one ``X = [s_target, f~_1, ..., f~_L]``;
  the score of lane l at step t is ``MLP(S_l + e_t)``.

Valid lanes are packed to the front (in their given order, nearest first from the
converters) before the scan, so padding never precedes a valid lane in the causal
scan. The scan then runs on the first ``n = max_b valid_count_b`` packed lanes only
(at least one): every operation of a Mamba layer is per token or causal, so the valid
lanes' states do not depend on the padding after them, and padded lanes' logits are
masked anyway. In training, dropout noise is drawn at the full [M, S, D] shape and cut
to the kept tokens, so the random stream is the one the untrimmed scan draws. Scores: ``p_{l,t} = softmax_l(MLP(S_l))`` over valid lanes; invalid lanes get
the logit ``MASKED_LOGIT`` = -1e9 (a sample without lanes yields a uniform, finite row).
Top-c candidates per step are returned with their probabilities.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from mambapy.mamba import MambaBlock, MambaConfig
from torch import nn
from torch.utils.checkpoint import checkpoint

from trajllm.config import TrajLLMConfig
from trajllm.encoder import MLP
from trajllm.target_forward import dropout_noise

MASKED_LOGIT = -1e9  # logit of a padded lane: softmax weight exactly 0, sums stay finite
# selective scans of set_scan_kernel: the default choice, mambapy's parallel scan, mamba_ssm's
SCAN_KERNELS = ("auto", "mambapy", "mamba_ssm")


def instance_norm(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """Normalise every token over its feature dimension (no affine parameters)."""
    return F.layer_norm(x, (x.shape[-1],), eps=eps)


def _mamba_ssm_available() -> bool:
    try:
        import mamba_ssm.ops.selective_scan_interface  # noqa: F401
    except Exception:  # mamba_ssm absent or built for another CUDA: use mambapy
        return False
    return True


class LinearRecurrence(torch.autograd.Function):
    """``h_t = a_t * h_{t-1} + x_t`` along dim 1, ``h_0 = x_0`` (``a_0`` unused).

    Backward, with G = dL/dh: ``g_{S-1} = G_{S-1}``, ``g_t = G_t + a_{t+1} * g_{t+1}``;
    ``dL/dx = g``, ``dL/da_t = g_t * h_{t-1}`` (0 for t = 0).
    """

    @staticmethod
    def forward(ctx: Any, a: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        h = torch.empty_like(x)
        if x.shape[1]:
            h[:, 0] = x[:, 0]
        for t in range(1, x.shape[1]):
            torch.addcmul(x[:, t], a[:, t], h[:, t - 1], out=h[:, t])
        ctx.save_for_backward(a, h)
        return h

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        a, h = ctx.saved_tensors
        steps = h.shape[1]
        g = torch.empty_like(h)
        if steps:
            g[:, steps - 1] = grad[:, steps - 1]
        for t in range(steps - 2, -1, -1):
            torch.addcmul(grad[:, t], a[:, t + 1], g[:, t + 1], out=g[:, t])
        grad_a = torch.zeros_like(a)
        torch.mul(g[:, 1:], h[:, :-1], out=grad_a[:, 1:])
        return grad_a, g


def linear_recurrence(a: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """The scan ``h_t = a_t * h_{t-1} + x_t`` over dim 1 of [M, S, ...] tensors
    (what mambapy's ``pscan(a, x)`` computes), sequentially."""
    out: torch.Tensor = LinearRecurrence.apply(a, x)
    return out


class SequentialScanMambaBlock(MambaBlock):  # type: ignore[misc]
    """mambapy's block (same modules and parameters) whose CPU selective scan is
    :func:`linear_recurrence`; on CUDA, or with ``parallel_scan`` set (the reference the
    tests compare with), it is mambapy's own."""

    parallel_scan = False

    def selective_scan(
        self,
        x: torch.Tensor,
        delta: torch.Tensor,
        A: torch.Tensor,  # noqa: N803 (the paper's names)
        B: torch.Tensor,  # noqa: N803
        C: torch.Tensor,  # noqa: N803
        D: torch.Tensor,  # noqa: N803
    ) -> torch.Tensor:
        """x, delta [M, S, ED], A [ED, N], B, C [M, S, N], D [ED] -> y [M, S, ED]:
        ``h_t = exp(delta_t A) * h_{t-1} + (delta_t B_t) x_t``, ``y_t = h_t C_t + D x_t``."""
        if x.is_cuda or self.parallel_scan:
            y: torch.Tensor = super().selective_scan(x, delta, A, B, C, D)
            return y
        decay = torch.exp(delta.unsqueeze(-1) * A)  # [M, S, ED, N]
        drive = delta.unsqueeze(-1) * B.unsqueeze(2) * x.unsqueeze(-1)  # [M, S, ED, N]
        hs = linear_recurrence(decay, drive)
        return (hs @ C.unsqueeze(-1)).squeeze(3) + D * x


def keep_scan_eager() -> None:
    """Make :meth:`SequentialScanMambaBlock.selective_scan` run eager under
    ``torch.compile`` (``torch.compiler.disable``, module doc); calling it again is a no-op."""
    scan = SequentialScanMambaBlock.__dict__["selective_scan"]
    if not getattr(scan, "_trajllm_eager", False):
        eager = torch.compiler.disable(scan)
        eager._trajllm_eager = True
        SequentialScanMambaBlock.selective_scan = eager  # type: ignore[method-assign]


def _dropout(module: nn.Module, x: torch.Tensor, full_length: int | None) -> torch.Tensor:
    """``module(x)`` for x [M, S, D]; with ``full_length`` the noise is drawn at
    [M, full_length, D] (what the untrimmed sequence draws) and cut to the first S tokens."""
    if full_length is None or full_length == x.shape[1]:
        out: torch.Tensor = module(x)
        return out
    noise = dropout_noise(module, (x.shape[0], full_length, x.shape[2]), x)
    return x if noise is None else x * noise[:, : x.shape[1]]


class MambaLayer(nn.Module):
    """Algorithm 1, lines 1-14: Mamba block, dropout, residuals, feed-forward, IN."""

    def __init__(self, hidden: int, expand: int, state: int, conv: int, dropout: float) -> None:
        super().__init__()
        self.mamba_config = MambaConfig(
            d_model=hidden, n_layers=1, d_state=state, expand_factor=expand, d_conv=conv
        )
        self.block = SequentialScanMambaBlock(self.mamba_config)
        self._cuda_kernel = _mamba_ssm_available()
        self.kernel = "auto"  # see LaneAwareModule.set_scan_kernel
        self.drop = nn.Dropout(dropout)
        self.ffn = nn.Sequential(
            nn.Linear(hidden, 4 * hidden), nn.ReLU(inplace=True), nn.Linear(4 * hidden, hidden)
        )

    def forward(self, x: torch.Tensor, full_length: int | None = None) -> torch.Tensor:
        """x [M, S, D] -> [M, S, D]; ``full_length`` (>= S): the sequence length whose
        dropout noise is drawn (x being its first S tokens)."""
        use_cuda = self._cuda_kernel and x.is_cuda and x.dtype == torch.float32
        if self.kernel == "mamba_ssm" and not use_cuda:
            raise RuntimeError(
                f"the mamba_ssm scan kernel was forced but the input is {x.dtype} on {x.device}; "
                "it runs float32 CUDA tensors only"
            )
        if use_cuda != self.block.config.use_cuda:
            self.block.config.use_cuda = use_cuda
            if use_cuda:
                from mamba_ssm.ops.selective_scan_interface import selective_scan_fn

                self.block.selective_scan_cuda = torch.compiler.disable(selective_scan_fn)
        q = self.block(instance_norm(x))
        q_res = instance_norm(_dropout(self.drop, q, full_length)) + x
        return instance_norm(_dropout(self.drop, self.ffn(q_res), full_length)) + q_res


def pack_valid(mask: torch.Tensor) -> torch.Tensor:
    """Stable permutation [B, L] putting valid entries first in their original order."""
    key = (~mask).to(torch.int64) * mask.shape[1] + torch.arange(mask.shape[1], device=mask.device)
    return torch.argsort(key, dim=1)


class LaneAwareModule(nn.Module):
    """s_target [B, D], lanes f~ [B, L, D] -> lane logits [B, F, L] and top-c candidates."""

    def __init__(self, config: TrajLLMConfig) -> None:
        super().__init__()
        d = config.hidden
        self.future_steps = config.future_steps
        self.top_c = config.top_c
        self.scan = config.lane_scan
        self.checkpoint = config.lane_checkpoint
        width = 2 * d if self.scan == "concat" else d
        # every parameter is used in every forward (DDP needs no find_unused_parameters)
        self.step_embedding: nn.Parameter | None = (
            None
            if self.scan == "concat"
            else nn.Parameter(torch.randn(config.future_steps, d) * 0.02)
        )
        self.layers = nn.ModuleList(
            MambaLayer(
                width, config.mamba_expand, config.mamba_state, config.mamba_conv, config.dropout
            )
            for _ in range(config.mamba_layers)
        )
        self.score = MLP(width, config.future_steps if self.scan == "concat" else 1)
        self.use_reference_path = False
        self.scan_kernel = "auto"

    def set_reference_path(self, on: bool) -> None:
        """``on``: scan every lane slot with mambapy's parallel scan (the code before the
        trimmed sequential scan, kept as the reference it is tested against)."""
        self.use_reference_path = on
        self._set_parallel_scan()

    def _set_parallel_scan(self) -> None:
        """mambapy's parallel scan in every layer when the reference path or the
        ``mambapy`` kernel asks for it (the one place both settings meet)."""
        parallel = self.use_reference_path or self.scan_kernel == "mambapy"
        for layer in self.layers:
            assert isinstance(layer, MambaLayer)
            layer.block.parallel_scan = parallel

    def set_scan_kernel(self, kernel: str) -> None:
        """Which selective scan the Mamba layers run (same parameters either way):

        - ``auto`` (the default): on CPU :func:`linear_recurrence`; on CUDA the fused
          ``mamba_ssm`` kernel for float32 inputs when it imports, else mambapy's
          parallel scan;
        - ``mambapy``: mambapy's parallel scan on every device;
        - ``mamba_ssm``: the fused kernel; RuntimeError here when it does not import,
          and in ``forward`` for an input that is not float32 on CUDA.
        """
        if kernel not in SCAN_KERNELS:
            raise ValueError(f"unknown scan kernel {kernel!r}; choose one of {SCAN_KERNELS}")
        available = _mamba_ssm_available()
        if kernel == "mamba_ssm" and not available:
            raise RuntimeError(
                "the mamba_ssm scan kernel was asked for, but mamba_ssm does not import"
            )
        self.scan_kernel = kernel
        for layer in self.layers:
            assert isinstance(layer, MambaLayer)
            layer.kernel = kernel
            layer._cuda_kernel = available if kernel == "auto" else kernel == "mamba_ssm"
        self._set_parallel_scan()

    def _scan(self, seq: torch.Tensor, full_length: int | None = None) -> torch.Tensor:
        """The Mamba layers; recomputed in backward when ``lane_checkpoint`` is set and
        there are two or more layers. ``full_length``: see :meth:`MambaLayer.forward`.

        Checkpointing bounds the saved scan tensors to one layer's at a time; with a single
        layer that is what training keeps anyway (its recomputed tensors live beside every
        other saved activation, as without checkpointing), so the recomputation would
        only cost time. Either way the values, gradients and random draws are the same
        (the recomputation replays the saved generator state).
        """
        recompute = self.checkpoint and len(self.layers) > 1
        for layer in self.layers:
            if recompute and self.training and torch.is_grad_enabled():
                seq = checkpoint(layer, seq, full_length, use_reentrant=False)
            else:
                seq = layer(seq, full_length)
        return seq

    def forward(
        self, target: torch.Tensor, lanes: torch.Tensor, lane_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Returns ``(lane_logits [B,F,L], cand_index [B,F,c], cand_prob [B,F,c], cand_mask [B,F,c])``."""
        b, num_lanes, d = lanes.shape
        steps = self.future_steps
        order = pack_valid(lane_mask)
        # the first n packed lanes hold every valid one (n >= 1 keeps every parameter in
        # the graph, so each gets a gradient, zero when no sample has a lane)
        n = num_lanes
        if b and not self.use_reference_path:
            n = min(num_lanes, max(1, int(lane_mask.sum(1).max().item())))
        packed = torch.gather(lanes, 1, order[:, :n, None].expand(-1, -1, d))
        if self.scan == "concat":
            if num_lanes == 0:
                packed_logits = lanes.new_zeros(b, steps, 0).float()
            else:
                seq = torch.cat([target[:, None].expand(-1, n, -1), packed], -1)
                packed_logits = self.score(self._scan(seq, num_lanes)).transpose(1, 2).float()
        else:
            assert self.step_embedding is not None
            if self.scan == "per_step":
                first = target[:, None, :] + self.step_embedding[None]  # [B, F, D]
                seq = torch.cat([first[:, :, None], packed[:, None].expand(-1, steps, -1, -1)], 2)
                seq = self._scan(seq.reshape(b * steps, n + 1, d), num_lanes + 1)
                lane_states = seq[:, 1:].reshape(b, steps, n, d)
            else:
                seq = self._scan(torch.cat([target[:, None], packed], 1), num_lanes + 1)
                lane_states = seq[:, None, 1:] + self.step_embedding[None, :, None]  # [B,F,n,D]
            packed_logits = self.score(lane_states).squeeze(-1).float()  # [B, F, n]
        if n < num_lanes:  # the trimmed lanes are padding in every sample: masked below
            packed_logits = F.pad(packed_logits, (0, num_lanes - n))
        logits = torch.empty_like(packed_logits)
        logits.scatter_(2, order[:, None].expand(-1, steps, -1), packed_logits)
        logits = logits.masked_fill(~lane_mask[:, None], MASKED_LOGIT)
        probs = logits.softmax(-1)
        c = min(self.top_c, num_lanes)
        cand_prob, cand_index = probs.topk(c, dim=-1)
        valid_count = lane_mask.sum(-1)  # [B]
        cand_mask = (
            torch.arange(c, device=lanes.device)[None, None] < valid_count[:, None, None]
        ).expand(-1, steps, -1)
        return logits, cand_index, cand_prob * cand_mask, cand_mask
