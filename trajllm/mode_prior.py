"""A kinematic prior on the mode probabilities (an option beyond the paper).

With ``mode_prior="constant_velocity"`` the decoder's logits become

    logit'_k = logit_k - beta * d_k,    d_k = (1/F) sum_t ||sg(mu_{k,t}) - c_t||_2 / S,

where mu_k are mode k's locations (``sg``: detached, so the prior trains only the
classifier, never pulls the trajectories), c_t = p_0 + t * dt * v is the target's
constant-velocity extrapolation (p_0 its current position, v = (p_0 - p_{-1}) / dt
from the last two valid history points, 0 with fewer: ``trajbench.interface.kinematics``, the same
rule as ``trajbench.baselines.physics.constant_velocity``), S = ``POSITION_SCALE`` (10 m) and
``beta = softplus(w)`` one learned scalar, initialised at 1 (a mode 10 m from the
extrapolation starts e times less likely). The winner cross-entropy trains w with the
head's MLP. Why: the MLP learns the training scenes' ranking but it does not transfer
to held-out scenes (``docs/decisions/004-mode-head-diagnosis.md``); a single scalar on a physical
distance cannot memorise scenes.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from trajbench.interface.kinematics import constant_velocity_path
from trajllm.encoder import POSITION_SCALE


class ConstantVelocityPrior(nn.Module):
    """``-beta * d_k`` [B, K] (see the module docstring); ``beta = softplus(w)``."""

    def __init__(self, initial_beta: float = 1.0) -> None:
        super().__init__()
        # softplus^-1(beta) = log(exp(beta) - 1)
        self.raw_beta = nn.Parameter(torch.tensor(math.log(math.expm1(initial_beta))))

    @property
    def beta(self) -> torch.Tensor:
        return F.softplus(self.raw_beta)

    def forward(
        self, loc: torch.Tensor, history: torch.Tensor, history_mask: torch.Tensor
    ) -> torch.Tensor:
        path = constant_velocity_path(history.to(loc.dtype), history_mask, loc.shape[2])
        distance = (loc.detach() - path[:, None]).norm(dim=-1).mean(-1) / POSITION_SCALE
        return -self.beta.to(loc.dtype) * distance
