"""Argoverse 2 motion-forecasting metrics at AV2's conventions, as pure numpy functions.

Notation as in :mod:`trajbench.eval.metrics`: K predicted modes ``P[k, t]`` with
probabilities ``p[k]``, ground truth ``G[t]`` over F future steps (AV2: 60 at 10 Hz),
``e[k, t] = ||P[k, t] - G[t]||_2``. AV2 futures are complete (focal and scored tracks
are observed at every step), so there is no mask: every step counts.

Conventions (``av2.datasets.motion_forecasting.eval.metrics``, av2 0.3.6, and the
AV2 leaderboard's definitions):

- **The best mode is chosen by the endpoint.** ``best = argmin_k e[k, F-1]`` over the
  top-k modes (the k most probable, ties to the lower index; at k = K = 6 every mode).
  On an exact FDE tie the most probable mode wins.
- ``av2_minADE_k = (1/F) sum_t e[best, t]``: the ADE *of the min-FDE mode*. This is
  not :func:`trajbench.eval.metrics.min_ade` (the least ADE over the modes), which is
  never larger.
- ``av2_minFDE_k = e[best, F-1]`` (equals ``minFDE_k``).
- ``av2_MR_k = 1`` iff ``av2_minFDE_k > 2 m`` (strict; equals ``MR_endpoint_k``; never
  the nuScenes pointwise miss).
- ``av2_brier_minFDE_k = av2_minFDE_k + (1 - p[best])^2`` with ``p`` as submitted
  (av2's ``compute_brier_fde(normalize=False)``; AV2 requires the K = 6 probabilities
  to sum to 1). ``brier_minFDE_k`` of :mod:`trajbench.eval.metrics` renormalises over
  the top k, so the two differ only for k < K or probabilities not summing to 1.

Multi-agent ("multi-world") metrics: a scenario has M scored tracks, each with K
trajectories, and one probability per *world* k shared by all its tracks
(``ChallengeSubmission``'s scenario probabilities). Per scenario:

- ``worldFDE[k] = (1/M) sum_m e_m[k, F-1]`` and ``worldADE[k] = (1/M) sum_m ADE_m[k]``
  (av2 ``compute_world_fde`` / ``compute_world_ade``); ``best = argmin_k worldFDE[k]``;
- ``av2_world_minFDE = worldFDE[best]``, ``av2_world_minADE = worldADE[best]``;
- ``av2_world_brier_minFDE = worldFDE[best] + (1 - p[best])^2``
  (= av2 ``compute_world_brier_fde(...)[best]``);
- misses: ``e_m[best, F-1] > 2 m`` per track (av2 ``compute_world_misses(...)[:, best]``).

Dataset values: minADE / minFDE / brier are plain means over samples (single-agent)
or scenarios (multi-agent); ``av2_world_MR`` is the *actor* miss rate, the missed
tracks over all scored tracks of all scenarios (the leaderboard's "actor MR"), with
the per-scenario fraction given too (``av2_world_MR_scenario``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from trajbench.core.arrays import NDArrayAny
from trajbench.eval.metrics import (
    AV2_METRIC_NAMES,
    AV2_WORLD_METRIC_NAMES,
    MISS_THRESHOLD_M,
    rank_modes,
)

AV2_K = 6
AV2_FUTURE_STEPS = 60
AV2_SINGLE_AGENT_METRICS = AV2_METRIC_NAMES
AV2_MULTI_AGENT_METRICS = AV2_WORLD_METRIC_NAMES


def _float(value: Any, name: str) -> NDArrayAny:
    array = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains non-finite values")
    return array


def _check_single(
    trajectories: Any, probabilities: Any, future: Any
) -> tuple[NDArrayAny, NDArrayAny, NDArrayAny]:
    traj = _float(trajectories, "trajectories")
    if traj.ndim != 4 or traj.shape[-1] != 2 or 0 in traj.shape:
        raise ValueError(f"trajectories must be [B, K, F, 2] with K, F >= 1, got {traj.shape}")
    b, k, f, _ = traj.shape
    probs = _float(probabilities, "probabilities")
    if probs.shape != (b, k):
        raise ValueError(f"probabilities must be [B, K] = {(b, k)}, got {probs.shape}")
    if np.any((probs < 0) | (probs > 1)):
        raise ValueError("probabilities must lie in [0, 1] (av2 refuses others)")
    gt = _float(future, "future")
    if gt.shape != (b, f, 2):
        raise ValueError(f"future must be [B, F, 2] = {(b, f, 2)}, got {gt.shape}")
    return traj, probs, gt


def _top_k(traj: NDArrayAny, probs: NDArrayAny, k: int) -> tuple[NDArrayAny, NDArrayAny]:
    """The k most probable modes in rank order: ([B, k, F, 2], [B, k])."""
    if not 1 <= int(k) <= traj.shape[1]:
        raise ValueError(f"k must be in [1, K={traj.shape[1]}], got {k}")
    order = rank_modes(probs)[:, : int(k)]
    rows = np.arange(traj.shape[0])[:, None]
    return traj[rows, order], probs[rows, order]


def av2_single_agent_per_sample(
    trajectories: Any,
    probabilities: Any,
    future: Any,
    k: int = AV2_K,
    threshold: float = MISS_THRESHOLD_M,
) -> dict[str, NDArrayAny]:
    """Per-sample [B] ``av2_minADE_k``, ``av2_minFDE_k``, ``av2_MR_k``,
    ``av2_brier_minFDE_k`` (see the module docstring).

    trajectories [B, K, F, 2], probabilities [B, K] in [0, 1], future [B, F, 2]."""
    traj, probs, gt = _check_single(trajectories, probabilities, future)
    traj, probs = _top_k(traj, probs, k)
    errors = np.linalg.norm(traj - gt[:, None], axis=-1)  # [B, k, F]
    ade = errors.mean(axis=-1)
    fde = errors[:, :, -1]
    best = np.argmin(fde, axis=1)  # first minimum = the most probable on a tie
    rows = np.arange(len(best))
    min_fde = fde[rows, best]
    return {
        f"av2_minADE_{k}": ade[rows, best],
        f"av2_minFDE_{k}": min_fde,
        f"av2_MR_{k}": (min_fde > threshold).astype(np.float64),
        f"av2_brier_minFDE_{k}": min_fde + (1.0 - probs[rows, best]) ** 2,
    }


def av2_single_agent_metrics(
    trajectories: Any,
    probabilities: Any,
    future: Any,
    ks: Sequence[int] = (1, AV2_K),
    threshold: float = MISS_THRESHOLD_M,
) -> dict[str, float]:
    """Dataset means of :func:`av2_single_agent_per_sample` for each k in ``ks``."""
    out: dict[str, float] = {}
    for k in ks:
        per_sample = av2_single_agent_per_sample(trajectories, probabilities, future, k, threshold)
        out.update({name: float(values.mean()) for name, values in per_sample.items()})
    return out


def av2_world_per_scenario(
    trajectories: Any,
    probabilities: Any,
    future: Any,
    scenario_index: Any,
    threshold: float = MISS_THRESHOLD_M,
) -> dict[str, NDArrayAny]:
    """Multi-world metrics per scenario, all scenarios at once.

    Inputs, one row per scored track of every scenario: trajectories [N, K, F, 2] (row
    n's k-th trajectory belongs to world k of its scenario), probabilities [N, K] (the
    scenario's world probabilities, the same on every row of a scenario), future
    [N, F, 2] and ``scenario_index`` [N] in 0..S-1 (every scenario has a row).

    Returns arrays over the S scenarios: ``av2_world_minADE``, ``av2_world_minFDE``,
    ``av2_world_brier_minFDE``, ``best_world`` (int), ``misses`` (missed tracks in the
    best world) and ``actors`` (M); and ``track_missed`` [N] (1.0 = the track's best-world
    endpoint error > threshold).
    """
    traj, probs, gt = _check_single(trajectories, probabilities, future)
    index = np.asarray(scenario_index)
    if index.shape != (traj.shape[0],) or not np.issubdtype(index.dtype, np.integer):
        raise ValueError(f"scenario_index must be [N] integers, got {index.shape} {index.dtype}")
    scenarios = int(index.max()) + 1 if len(index) else 0
    actors = np.bincount(index, minlength=scenarios)
    if np.any(actors == 0):
        raise ValueError(f"scenarios {np.flatnonzero(actors == 0).tolist()} have no track")
    world_p = np.zeros((scenarios, traj.shape[1]))
    world_p[index] = probs
    if not np.array_equal(world_p[index], probs):
        raise ValueError("the tracks of a scenario must share its world probabilities")
    errors = np.linalg.norm(traj - gt[:, None], axis=-1)  # [N, K, F]
    ade, fde = errors.mean(axis=-1), errors[:, :, -1]
    world_fde = np.zeros((scenarios, traj.shape[1]))
    world_ade = np.zeros_like(world_fde)
    np.add.at(world_fde, index, fde)
    np.add.at(world_ade, index, ade)
    world_fde /= actors[:, None]
    world_ade /= actors[:, None]
    best = np.argmin(world_fde, axis=1)
    rows = np.arange(scenarios)
    track_missed = (fde[np.arange(len(index)), best[index]] > threshold).astype(np.float64)
    return {
        "av2_world_minADE": world_ade[rows, best],
        "av2_world_minFDE": world_fde[rows, best],
        "av2_world_brier_minFDE": world_fde[rows, best] + (1.0 - world_p[rows, best]) ** 2,
        "best_world": best,
        "misses": np.bincount(index, weights=track_missed, minlength=scenarios),
        "actors": actors,
        "track_missed": track_missed,
    }


def av2_world_metrics(
    trajectories: Any,
    probabilities: Any,
    future: Any,
    scenario_index: Any,
    threshold: float = MISS_THRESHOLD_M,
) -> dict[str, float]:
    """Dataset values of the multi-world metrics, suffixed with K: world minADE / minFDE /
    brier as means over scenarios, ``av2_world_MR_K`` = missed tracks / scored tracks,
    ``av2_world_MR_scenario_K`` = the mean over scenarios of each one's missed fraction."""
    per = av2_world_per_scenario(trajectories, probabilities, future, scenario_index, threshold)
    k = np.asarray(trajectories).shape[1]
    return {
        f"av2_world_minADE_{k}": float(per["av2_world_minADE"].mean()),
        f"av2_world_minFDE_{k}": float(per["av2_world_minFDE"].mean()),
        f"av2_world_MR_{k}": float(per["misses"].sum() / per["actors"].sum()),
        f"av2_world_MR_scenario_{k}": float((per["misses"] / per["actors"]).mean()),
        f"av2_world_brier_minFDE_{k}": float(per["av2_world_brier_minFDE"].mean()),
    }
