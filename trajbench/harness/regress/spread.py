"""Traj-LLM's numbers over several seeds: their mean (:func:`seed_mean`) and the measured
tolerance from their spread (:func:`spread_tolerance`; the formula is in
:mod:`trajbench.harness.regress`)."""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping, Sequence
from typing import Any

from trajbench.core.errors import ConfigError, DataError
from trajbench.harness.regress.config import SPREAD_Z


def seed_mean(
    per_seed: Mapping[int, Mapping[str, float]], seeds: Sequence[int]
) -> dict[str, float]:
    """``m = (1/n) * sum_s m_s`` by metric over ``seeds`` (n of them; every seed must have
    every metric of the first)."""
    if not seeds:
        raise ConfigError("regression: a mean over no seeds")
    absent = [s for s in seeds if s not in per_seed]
    if absent:
        raise DataError(f"regression: no measurement for seeds {absent}")
    names = sorted(per_seed[seeds[0]])
    for s in seeds:
        if sorted(per_seed[s]) != names:
            raise DataError(f"regression: seed {s} has metrics {sorted(per_seed[s])}, not {names}")
    return {name: math.fsum(per_seed[s][name] for s in seeds) / len(seeds) for name in names}


def spread_tolerance(
    per_seed: Mapping[int, Mapping[str, float]],
    spread_seeds: Sequence[int],
    n: int,
    z: float = SPREAD_Z,
) -> dict[str, Any]:
    """The measured Traj-LLM tolerance (:mod:`trajbench.harness.regress`): by metric, ``sd`` = the sample
    standard deviation (ddof 1) over ``spread_seeds`` and ``allowed`` = ``z * sd *
    sqrt(2 / n)``, the bound on the change of a mean of ``n`` seeds that a pure round-off
    change (a change of seed, on a chaotic run) exceeds with probability ~P(Z > z). The
    fixed floor is applied on top by :func:`compare`."""
    if len(spread_seeds) < 3 or n < 1:
        raise ConfigError(f"regression: a spread needs >= 3 seeds and n >= 1, got {spread_seeds}")
    seeds = list(spread_seeds)
    names = sorted(seed_mean(per_seed, seeds))
    sd = {name: statistics.stdev(per_seed[s][name] for s in seeds) for name in names}
    factor = z * math.sqrt(2.0 / n)
    return {
        "formula": "allowed = max(abs + rel * |b|, z * sd * sqrt(2 / n)); sd over seeds (ddof 1)",
        "z": z,
        "n": n,
        "seeds": seeds,
        "sd": sd,
        "allowed": {name: factor * value for name, value in sd.items()},
    }
