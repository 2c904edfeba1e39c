"""Kinematic extrapolations shared by the learned models (below ``trajllm`` and
``baselines``, which may not import each other).

The constant-velocity path of a target, in torch (``trajbench.baselines.physics.constant_velocity``
is the same rule on numpy arrays, and a test pins the two equal):

    c_t = p_0 + t * dt * v,   t = 1..F,   v = (p_0 - p_{-1}) / dt

with p_0 the current (last) history point, v from the last two history points when both
are valid and 0 otherwise, and dt the grid's step (``Batch.step_s``); dt cancels,
c_t = p_0 + t (p_0 - p_{-1}), so the path is the same on every grid.
"""

from __future__ import annotations

import torch

from trajbench import schema

DT_S = 1.0 / schema.SAMPLE_RATE_HZ


def constant_velocity_path(
    history: torch.Tensor, history_mask: torch.Tensor, steps: int, dt: float = DT_S
) -> torch.Tensor:
    """c [B, F, 2] (see the module docstring) from a [B, H, 2] history whose last index is
    the current position and its [B, H] validity mask."""
    mask = history_mask.bool()
    p0 = history[:, -1]
    if history.shape[1] >= 2:
        has_two = mask[:, -1] & mask[:, -2]
        velocity = torch.where(has_two[:, None], (p0 - history[:, -2]) / dt, torch.zeros_like(p0))
    else:
        velocity = torch.zeros_like(p0)
    t = dt * torch.arange(1, steps + 1, device=history.device, dtype=history.dtype)
    return p0[:, None] + t[None, :, None] * velocity[:, None]
