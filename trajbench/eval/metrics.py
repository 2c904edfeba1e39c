"""Trajectory prediction metrics as small pure numpy functions.

Notation (all distances in metres): a sample has K predicted modes ``P[k, t]`` with
probabilities ``p[k]``, the ground truth ``G[t]`` and a validity mask ``m[t]`` over the
F future steps. ``e[k, t] = ||P[k, t] - G[t]||_2`` is the displacement error.

Conventions (the nuScenes devkit 1.2.0, ``nuscenes/eval/prediction/metrics.py``,
config ``predict_2020_icra``: k in {1, 5, 10}, 6 s at 2 Hz, tolerance 2 m):

- **Ranking.** Modes are ranked by probability, highest first; the top-k are the k
  most probable. Ties are broken by the lower mode index first (a stable descending
  sort, as Argoverse's and LAformer's evaluation code do). The devkit ranks with
  ``np.flip(np.argsort(p))``, whose order among *exactly equal* probabilities depends
  on numpy's sort kernel (on small arrays it puts the higher index first); the two
  agree whenever the probabilities are distinct, or tied modes are all inside or all
  outside the top k.
- **k larger than K** raises ``ValueError`` (the devkit silently reports the K-mode value
  under the larger k's name; a table should not).
- **Per sample, then mean.** Every metric function returns one value per sample (shape
  [B]); the dataset value is the plain mean over samples (the devkit's ``RowMean``).
  :func:`compute_metrics` returns those means.
- **Masks.** ``future_mask`` [B, F] marks valid steps (nuScenes futures are complete, so
  it is all True there). ADE averages over valid steps only, the maximum error runs over
  valid steps only, and FDE uses the last valid step. A sample without any valid step
  cannot be scored and raises ``ValueError``.

Metric definitions (``top_k`` = indices of the k most probable modes):

- ``minADE_k = min_{k' in top_k} sum_t m_t e[k', t] / sum_t m_t``  (devkit ``MinADEK``)
- ``minFDE_k = min_{k' in top_k} e[k', T]``, T = last valid step  (devkit ``MinFDEK``)
- ``MR_nuscenes_k = 1`` iff ``max_t m_t e[k', t] >= threshold`` for EVERY k' in top_k
  (devkit ``MissRateTopK_2``: pointwise maximum, ``>=`` is a miss, so a hit needs every
  step strictly closer than 2 m)
- ``MR_endpoint_k = 1`` iff ``minFDE_k > threshold`` (Argoverse, LAformer and most papers'
  "MR"; strict ``>`` as in Argoverse's ``fde > miss_threshold``). Every endpoint miss is a
  nuScenes miss (FDE <= max error), so ``MR_endpoint_k <= MR_nuscenes_k`` always.
- ``brier_minFDE_k = minFDE_k + (1 - p~_best)^2`` with ``p~ = p / sum_{top_k} p`` the
  probabilities renormalised over the top k, and ``best`` the minFDE mode among the top k
  (first in rank order on an exact FDE tie). This is Argoverse's ``brier-minFDE``
  (``eval_forecasting.py`` renormalises the pruned top-k probabilities; Argoverse 2's
  leaderboard uses all K = 6 modes with probabilities summing to 1, where the
  renormalisation is the identity).
- ``offroad``: per sample, the fraction of modes whose path is not entirely inside the
  drivable area (devkit ``OffRoadRate``; see :func:`offroad_rate` for how the path is
  checked).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import shapely

from trajbench.core.arrays import NDArrayAny
from trajbench.core.geometry import to_global_batch

MISS_THRESHOLD_M = 2.0
METRIC_NAMES = ("minADE", "minFDE", "MR_endpoint", "MR_nuscenes", "brier_minFDE")
# Argoverse 2's conventions (trajbench.eval.av2_metrics), under names of their own.
AV2_METRIC_NAMES = ("av2_minADE", "av2_minFDE", "av2_MR", "av2_brier_minFDE")
AV2_WORLD_METRIC_NAMES = (
    "av2_world_minADE",
    "av2_world_minFDE",
    "av2_world_MR",
    "av2_world_brier_minFDE",
)
# What a table or the scorer prints beside each metric: its convention in a few words.
METRIC_CONVENTIONS = {
    "minADE": "minADE (nuScenes: least ADE of the top-k modes)",
    "minFDE": "minFDE (least final error of the top-k modes)",
    "MR_nuscenes": "MR (nuScenes: every top-k mode's max error >= 2 m)",
    "MR_endpoint": "MR (endpoint: minFDE > 2 m)",
    "brier_minFDE": "brier-minFDE (top-k probabilities renormalised)",
    "av2_minADE": "minADE (AV2: ADE of the min-FDE mode)",
    "av2_minFDE": "minFDE (AV2)",
    "av2_MR": "MR (AV2: minFDE > 2 m)",
    "av2_brier_minFDE": "brier-minFDE (AV2: probability as submitted)",
    "av2_world_minADE": "world minADE (AV2 multi-agent: ADE of the min-FDE world)",
    "av2_world_minFDE": "world minFDE (AV2 multi-agent: least mean FDE over worlds)",
    "av2_world_MR": "actor MR (AV2 multi-agent: tracks > 2 m in the best world)",
    "av2_world_brier_minFDE": "world brier-minFDE (AV2 multi-agent)",
}


# --------------------------------------------------------------------------- inputs


def _as_array(value: Any, name: str) -> NDArrayAny:
    """A float64/bool numpy view of an array-like or a (possibly GPU) torch tensor."""
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    array = np.asarray(value)
    if array.dtype == bool:
        return array
    if not np.issubdtype(array.dtype, np.number):
        raise ValueError(f"{name}: expected a numeric array, got dtype {array.dtype}")
    return array.astype(np.float64, copy=False)


def _check(
    trajectories: Any,
    probabilities: Any | None,
    future: Any | None,
    future_mask: Any | None,
) -> tuple[NDArrayAny, NDArrayAny | None, NDArrayAny | None, NDArrayAny | None]:
    traj = _as_array(trajectories, "trajectories")
    if traj.ndim != 4 or traj.shape[-1] != 2:
        raise ValueError(f"trajectories must be [B, K, F, 2], got shape {traj.shape}")
    b, k, f, _ = traj.shape
    if k == 0 or f == 0:
        raise ValueError(f"trajectories must hold at least one mode and one step, got {traj.shape}")
    if not np.all(np.isfinite(traj)):
        raise ValueError("trajectories contain non-finite values")
    probs = None
    if probabilities is not None:
        probs = _as_array(probabilities, "probabilities")
        if probs.shape != (b, k):
            raise ValueError(f"probabilities must be [B, K] = {(b, k)}, got {probs.shape}")
        if not np.all(np.isfinite(probs)) or np.any(probs < 0):
            raise ValueError("probabilities must be finite and non-negative")
    gt = None
    mask = None
    if future is not None:
        gt = _as_array(future, "future")
        if gt.shape != (b, f, 2):
            raise ValueError(f"future must be [B, F, 2] = {(b, f, 2)}, got {gt.shape}")
        if future_mask is None:
            mask = np.ones((b, f), dtype=bool)
        else:
            mask = np.asarray(_as_array(future_mask, "future_mask")).astype(bool)
            if mask.shape != (b, f):
                raise ValueError(f"future_mask must be [B, F] = {(b, f)}, got {mask.shape}")
        empty = np.flatnonzero(~mask.any(axis=1))
        if len(empty):
            raise ValueError(f"samples {empty.tolist()} have no valid future step to score")
        if not np.all(np.isfinite(gt[mask])):
            raise ValueError("future contains non-finite values at valid steps")
    return traj, probs, gt, mask


def _check_k(k: int, num_modes: int) -> int:
    k = int(k)
    if not 1 <= k <= num_modes:
        raise ValueError(f"k must be in [1, K={num_modes}], got {k}")
    return k


def _check_scored(
    trajectories: Any, probabilities: Any, future: Any, future_mask: Any | None, k: int
) -> tuple[NDArrayAny, NDArrayAny, NDArrayAny, NDArrayAny, int]:
    """The checked inputs of a per-sample top-k metric: (P, p, G, m, k), see :func:`_check`
    and :func:`_check_k` (the inputs are checked first, then k)."""
    traj, probs, gt, mask = _check(trajectories, probabilities, future, future_mask)
    assert probs is not None and gt is not None and mask is not None
    return traj, probs, gt, mask, _check_k(k, traj.shape[1])


# --------------------------------------------------------------------------- ranking


def rank_modes(probabilities: Any) -> NDArrayAny:
    """Mode indices [B, K] by decreasing probability; ties keep the lower index first."""
    probs = _as_array(probabilities, "probabilities")
    if probs.ndim != 2:
        raise ValueError(f"probabilities must be [B, K], got shape {probs.shape}")
    return np.argsort(-probs, axis=1, kind="stable")


def top_k_modes(trajectories: Any, probabilities: Any, k: int) -> tuple[NDArrayAny, NDArrayAny]:
    """The k most probable modes, in rank order: ([B, k, F, 2], [B, k])."""
    traj, probs, _, _ = _check(trajectories, probabilities, None, None)
    assert probs is not None
    k = _check_k(k, traj.shape[1])
    order = rank_modes(probs)[:, :k]
    rows = np.arange(traj.shape[0])[:, None]
    return traj[rows, order], probs[rows, order]


# --------------------------------------------------------------------------- per mode


def displacement_errors(trajectories: Any, future: Any) -> NDArrayAny:
    """e[b, k, t] = ||P[b, k, t] - G[b, t]||_2, shape [B, K, F]."""
    traj = _as_array(trajectories, "trajectories")
    gt = _as_array(future, "future")
    result: NDArrayAny = np.linalg.norm(traj - gt[:, None], axis=-1)
    return result


def ade_per_mode(trajectories: Any, future: Any, future_mask: Any | None = None) -> NDArrayAny:
    """ADE[b, k] = sum_t m_t e[b, k, t] / sum_t m_t, shape [B, K]."""
    traj, _, gt, mask = _check(trajectories, None, future, future_mask)
    assert gt is not None and mask is not None
    errors = displacement_errors(traj, gt)
    weights = mask[:, None, :].astype(np.float64)
    result: NDArrayAny = (errors * weights).sum(axis=-1) / weights.sum(axis=-1)
    return result


def last_valid_step(future_mask: NDArrayAny) -> NDArrayAny:
    """T[b] = index of the last True step of each row of a [B, F] mask."""
    mask = np.asarray(future_mask, dtype=bool)
    result: NDArrayAny = mask.shape[1] - 1 - np.argmax(mask[:, ::-1], axis=1)
    return result


def fde_per_mode(trajectories: Any, future: Any, future_mask: Any | None = None) -> NDArrayAny:
    """FDE[b, k] = e[b, k, T_b] at the last valid step T_b, shape [B, K]."""
    traj, _, gt, mask = _check(trajectories, None, future, future_mask)
    assert gt is not None and mask is not None
    errors = displacement_errors(traj, gt)
    last = last_valid_step(mask)
    return errors[np.arange(len(last)), :, last]


def max_error_per_mode(
    trajectories: Any, future: Any, future_mask: Any | None = None
) -> NDArrayAny:
    """MaxErr[b, k] = max over valid t of e[b, k, t], shape [B, K]."""
    traj, _, gt, mask = _check(trajectories, None, future, future_mask)
    assert gt is not None and mask is not None
    errors = displacement_errors(traj, gt)
    result: NDArrayAny = np.where(mask[:, None, :], errors, -np.inf).max(axis=-1)
    return result


def _ranked(per_mode: NDArrayAny, probabilities: NDArrayAny, k: int) -> NDArrayAny:
    """per_mode values of the top-k modes, in rank order: [B, k]."""
    order = rank_modes(probabilities)[:, :k]
    return np.take_along_axis(per_mode, order, axis=1)


# --------------------------------------------------------------------------- per sample


def min_ade(
    trajectories: Any, probabilities: Any, future: Any, k: int, future_mask: Any | None = None
) -> NDArrayAny:
    """minADE_k per sample [B]: min over the top-k modes of the masked mean error."""
    traj, probs, gt, mask, k = _check_scored(trajectories, probabilities, future, future_mask, k)
    result: NDArrayAny = _ranked(ade_per_mode(traj, gt, mask), probs, k).min(axis=1)
    return result


def min_fde(
    trajectories: Any, probabilities: Any, future: Any, k: int, future_mask: Any | None = None
) -> NDArrayAny:
    """minFDE_k per sample [B]: min over the top-k modes of the error at the last valid step."""
    traj, probs, gt, mask, k = _check_scored(trajectories, probabilities, future, future_mask, k)
    result: NDArrayAny = _ranked(fde_per_mode(traj, gt, mask), probs, k).min(axis=1)
    return result


def miss_rate_nuscenes(
    trajectories: Any,
    probabilities: Any,
    future: Any,
    k: int,
    threshold: float = MISS_THRESHOLD_M,
    future_mask: Any | None = None,
) -> NDArrayAny:
    """nuScenes miss indicator per sample [B] (1.0 = miss).

    miss = AND over the top-k modes of [max_t e[k', t] >= threshold]: a sample is a hit
    as soon as one top-k mode stays strictly within ``threshold`` at every valid step.
    """
    traj, probs, gt, mask, k = _check_scored(trajectories, probabilities, future, future_mask, k)
    mode_missed = max_error_per_mode(traj, gt, mask) >= threshold
    result: NDArrayAny = _ranked(mode_missed.astype(np.float64), probs, k).min(axis=1)
    return result


def miss_rate_endpoint(
    trajectories: Any,
    probabilities: Any,
    future: Any,
    k: int,
    threshold: float = MISS_THRESHOLD_M,
    future_mask: Any | None = None,
) -> NDArrayAny:
    """Endpoint (Argoverse) miss indicator per sample [B]: 1.0 iff minFDE_k > threshold."""
    return (min_fde(trajectories, probabilities, future, k, future_mask) > threshold).astype(
        np.float64
    )


def brier_min_fde(
    trajectories: Any, probabilities: Any, future: Any, k: int, future_mask: Any | None = None
) -> NDArrayAny:
    """brier-minFDE_k per sample [B] = minFDE_k + (1 - p~_best)^2.

    p~ = p / sum over the top-k of p (renormalised over the top k, as Argoverse's
    evaluation does); best = the top-k mode of least FDE, the most probable one on an
    exact tie. Raises if the top-k probabilities sum to 0.
    """
    traj, probs, gt, mask, k = _check_scored(trajectories, probabilities, future, future_mask, k)
    order = rank_modes(probs)[:, :k]
    fde = np.take_along_axis(fde_per_mode(traj, gt, mask), order, axis=1)
    top_p = np.take_along_axis(probs, order, axis=1)
    total = top_p.sum(axis=1)
    if np.any(total <= 0):
        bad = np.flatnonzero(total <= 0).tolist()
        raise ValueError(f"samples {bad}: the top-{k} probabilities sum to 0")
    best = np.argmin(fde, axis=1)  # first minimum = most probable among equal FDEs
    rows = np.arange(len(best))
    p_best = top_p[rows, best] / total
    result: NDArrayAny = fde[rows, best] + (1.0 - p_best) ** 2
    return result


# --------------------------------------------------------------------------- off-road


def to_global_trajectories(trajectories: Any, origin: Any, rotation: Any) -> NDArrayAny:
    """Batch-frame trajectories [B, K, F, 2] -> global: g = R(-theta_b) @ x + origin_b.

    The inverse of the schema's ``local = R(theta) @ (global - origin)``
    (:func:`trajbench.schema.to_global`), with R(a) = [[cos a, -sin a], [sin a, cos a]].
    """
    return to_global_batch(
        _as_array(trajectories, "trajectories"),
        _as_array(origin, "origin"),
        _as_array(rotation, "rotation"),
    )


def _densify(paths: NDArrayAny, points_per_step: int) -> NDArrayAny:
    """[N, F, 2] -> [N, (F - 1) * points_per_step + 1, 2], linear between the points."""
    if points_per_step <= 1 or paths.shape[1] < 2:
        return paths
    fractions = np.arange(points_per_step) / points_per_step  # [S]
    start, end = paths[:, :-1], paths[:, 1:]
    pieces = start[:, :, None] + fractions[None, None, :, None] * (end - start)[:, :, None]
    dense = pieces.reshape(paths.shape[0], -1, 2)
    return np.concatenate([dense, paths[:, -1:]], axis=1)


def offroad_rate(
    global_trajectories: Any,
    drivable: Any,
    locations: Sequence[str] | None = None,
    points_per_step: int = 10,
) -> NDArrayAny:
    """Per sample [B]: the fraction of its K modes not entirely inside the drivable area.

    offroad[b] = (1/K) * #{k : some point of path k lies outside A_b}, where A_b is the
    drivable area of sample b's location (global coordinates, as the converters write
    ``maps/<location>.drivable.wkb``). Path k is the polyline through the F predicted
    points, checked at ``points_per_step`` evenly spaced points per 0.5 s step (the
    predicted points included) with shapely's vectorised ``contains_xy`` on a prepared
    geometry; points exactly on the boundary count as outside. The devkit instead fits a
    cubic smoothing spline through the points and checks 200 samples of it on a
    0.1 m raster mask: the two agree except within about 0.1 m of the boundary.

    ``drivable`` is one shapely geometry for all samples, or a mapping location -> geometry
    (then ``locations`` [B] names each sample's map).
    """
    traj = _as_array(global_trajectories, "global_trajectories")
    if traj.ndim != 4 or traj.shape[-1] != 2:
        raise ValueError(f"global_trajectories must be [B, K, F, 2], got shape {traj.shape}")
    b, k, _, _ = traj.shape
    if isinstance(drivable, Mapping):
        if locations is None or len(locations) != b:
            raise ValueError("a mapping of drivable areas needs one location per sample")
        missing = sorted(set(locations) - set(drivable))
        if missing:
            raise ValueError(f"no drivable area for locations {missing}; have {sorted(drivable)}")
        groups: Iterable[tuple[Any, NDArrayAny]] = [
            (drivable[name], np.flatnonzero(np.asarray(locations) == name))
            for name in sorted(set(locations))
        ]
    else:
        groups = [(drivable, np.arange(b))]
    outside = np.zeros((b, k), dtype=bool)
    for geometry, rows in groups:
        shapely.prepare(geometry)
        dense = _densify(traj[rows].reshape(-1, traj.shape[2], 2), points_per_step)
        inside = shapely.contains_xy(geometry, dense[..., 0], dense[..., 1])
        outside[rows] = (~inside.all(axis=-1)).reshape(len(rows), k)
    result: NDArrayAny = outside.mean(axis=1)
    return result


# --------------------------------------------------------------------------- summary


def compute_per_sample_metrics(
    trajectories: Any,
    probabilities: Any,
    future: Any,
    future_mask: Any | None = None,
    ks: Sequence[int] = (5,),
    threshold: float = MISS_THRESHOLD_M,
) -> dict[str, NDArrayAny]:
    """Per-sample values [B] under the names ``{metric}_{k}`` of :data:`METRIC_NAMES`."""
    traj, probs, gt, mask = _check(trajectories, probabilities, future, future_mask)
    out: dict[str, NDArrayAny] = {}
    for k in ks:
        out[f"minADE_{k}"] = min_ade(traj, probs, gt, k, mask)
        out[f"minFDE_{k}"] = min_fde(traj, probs, gt, k, mask)
        out[f"MR_endpoint_{k}"] = miss_rate_endpoint(traj, probs, gt, k, threshold, mask)
        out[f"MR_nuscenes_{k}"] = miss_rate_nuscenes(traj, probs, gt, k, threshold, mask)
        out[f"brier_minFDE_{k}"] = brier_min_fde(traj, probs, gt, k, mask)
    return out


def compute_metrics(
    trajectories: Any,
    probabilities: Any,
    future: Any,
    future_mask: Any | None = None,
    ks: Sequence[int] = (5,),
    threshold: float = MISS_THRESHOLD_M,
) -> dict[str, float]:
    """Dataset means: keys ``minADE_{k}``, ``minFDE_{k}``, ``MR_endpoint_{k}``,
    ``MR_nuscenes_{k}``, ``brier_minFDE_{k}`` for each k in ``ks``.

    Inputs: trajectories [B, K, F, 2], probabilities [B, K], future [B, F, 2], optional
    future_mask [B, F] (numpy arrays or torch tensors, any device). Each value is the
    mean over the B samples of the per-sample metric (see the module docstring).
    """
    per_sample = compute_per_sample_metrics(
        trajectories, probabilities, future, future_mask, ks, threshold
    )
    return {name: float(values.mean()) for name, values in per_sample.items()}
