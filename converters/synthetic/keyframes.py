"""When a scene's keyframes are taken: 2 Hz on a 20 Hz lidar, so some are a sweep off.

A nuScenes keyframe is the lidar sweep (20 Hz, ``SWEEP_S`` apart) nearest to a camera
sync on the 2 Hz grid. Most keyframes lie within about a millisecond of that grid, and
some are a whole sweep early or late, in short runs. The converted real scenes show it:
on straight runs of interpolated boxes (three collinear boxes) the spacing changes by
|dt_{k+1} - dt_k| = |delta v| dt / v, which is below 2 ms for two thirds of the pairs,
close to 50 ms (one sweep) for a seventh and close to 100 ms for about 2 % (a single
keyframe off).

:func:`keyframe_times_us` draws t_k = k * 0.5 s + SWEEP_S * o_k + e_k, with
e_k ~ N(0, (jitter / 2.5)^2) clipped to +-jitter and o_k in {-1, 0, +1} a Markov chain:
from 0 a keyframe goes off with probability a, and an off keyframe stays off (same
sign) with probability b = 1 - 1 / run; the share of off keyframes is
share = a / (a + 1 - b), so a = share (1 - b) / (1 - share). A single off keyframe makes
|dt_{k+1} - dt_k| = 100 ms, the start and end of a longer run 50 ms twice each. With
runs of geometric length, the 50 ms pairs outnumber the 100 ms ones by (2 + 2 b) / (1 - b);
the real ratio, about 7, gives b = 5/9 (run = 2.25 keyframes) and the real 2 % of 100 ms
pairs a share of about 0.1 (the :class:`SynthConfig` defaults); the sub-sweep jitter of
+-0.5 ms (standard deviation 0.2 ms) puts about 30 % of the collinear pairs below 0.2 ms,
as in the real scenes.
"""

from __future__ import annotations

import numpy as np

SWEEP_S = 0.05  # s between two lidar sweeps (20 Hz)
KEYFRAME_S = 0.5  # s of the 2 Hz keyframe grid


def sweep_offsets(n: int, share: float, run: float, rng: np.random.Generator) -> np.ndarray:
    """(n,) ints in {-1, 0, 1}: the Markov chain of off-grid keyframes (module docstring)."""
    out = np.zeros(n, dtype=np.int64)
    if share <= 0.0 or n == 0:
        return out
    stay = 1.0 - 1.0 / run
    enter = share * (1.0 - stay) / (1.0 - share)
    draws = rng.random(n)
    signs = rng.choice([-1, 1], size=n)
    state = int(signs[0]) if draws[0] < share else 0
    out[0] = state
    for k in range(1, n):
        if state == 0:
            state = int(signs[k]) if draws[k] < enter else 0
        elif draws[k] >= stay:
            state = 0
        out[k] = state
    return out


def keyframe_times_us(
    n: int, jitter_ms: float, share: float, run: float, rng: np.random.Generator
) -> np.ndarray:
    """(n,) int64 microseconds from the first keyframe (module docstring)."""
    jitter = np.clip(rng.normal(0.0, jitter_ms / 2.5, n), -jitter_ms, jitter_ms)
    offsets = sweep_offsets(n, share, run, rng)
    seconds = np.arange(n) * KEYFRAME_S + SWEEP_S * offsets + jitter / 1000.0
    times_us = np.round(seconds * 1e6).astype(np.int64)
    return times_us - times_us[0]
