"""The Argoverse 2 motion-forecasting submission: write it, read and check it, score it.

The file is av2's ``ChallengeSubmission`` Parquet: one row per (scenario, track, mode)
with ``scenario_id``, ``track_id``, ``probability`` and ``predicted_trajectory_x`` /
``predicted_trajectory_y`` (F = 60 floats each, global frame, metres). A scenario's K
rows of each track are its K worlds: track m's j-th most probable row belongs to world
j, and the K world probabilities, the same for every track, sum to 1 (av2 checks
``np.isclose(1, sum)``). Single-agent: the focal track only; multi-agent: every scored
track.

Reading follows ``ChallengeSubmission.from_parquet``: the rows of a track ordered by
decreasing probability (stable here, so equal probabilities keep the file's order).
Scoring uses :mod:`trajbench.eval.av2_metrics` against the shards' ground truth.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from trajbench import schema
from trajbench.core.arrays import NDArrayAny
from trajbench.core.errors import DataError
from trajbench.eval.av2_metrics import (
    AV2_FUTURE_STEPS,
    AV2_K,
    av2_single_agent_per_sample,
    av2_world_per_scenario,
)
from trajbench.eval.submission.records import AlignedPredictions, scatter
from trajbench.eval.submission.truth import GroundTruth

AV2_COLUMNS = (
    "scenario_id",
    "track_id",
    "probability",
    "predicted_trajectory_x",
    "predicted_trajectory_y",
)


def world_probabilities(scenario: Sequence[str], probabilities: Any) -> NDArrayAny:
    """One probability per world and scenario, [N, K] again (row n gets its scenario's).

    The tracks of a scenario share their worlds' probabilities: where a predictor gave
    its tracks different ones (a marginal model), world k gets their mean over the
    scenario's tracks; then each scenario's K values are divided by their sum."""
    probs = np.asarray(probabilities, np.float64)
    names, index = np.unique(np.asarray(scenario, dtype=object).astype(str), return_inverse=True)
    total = np.zeros((len(names), probs.shape[1]))
    np.add.at(total, index, probs)
    sums = total.sum(axis=1, keepdims=True)
    if np.any(sums <= 0):
        raise DataError(f"scenario {names[int(np.argmin(sums))]!r}: probabilities sum to 0")
    result: NDArrayAny = (total / sums)[index]
    return result


def write_av2(
    path: Path | str,
    scenario: Sequence[str],
    track: Sequence[str],
    trajectories: Any,
    probabilities: Any,
) -> None:
    """Rows (scenario, track, mode) of global trajectories [N, K, F, 2] and per-target
    probabilities [N, K] (made world probabilities first, :func:`world_probabilities`),
    written atomically; non-finite coordinates are refused."""
    path = Path(path)
    traj = np.asarray(trajectories, np.float64)
    if not np.all(np.isfinite(traj)):
        raise DataError(f"{path}: refusing to write non-finite coordinates")
    probs = world_probabilities(scenario, probabilities)
    n, k, f, _ = traj.shape
    width = pa.array(np.arange(0, n * k * f + 1, f, dtype=np.int32))
    table = pa.table(
        {
            "scenario_id": pa.array([str(s) for s in scenario for _ in range(k)], pa.string()),
            "track_id": pa.array([str(t) for t in track for _ in range(k)], pa.string()),
            "probability": pa.array(probs.reshape(-1)),
            "predicted_trajectory_x": pa.ListArray.from_arrays(
                width, pa.array(traj[..., 0].reshape(-1))
            ),
            "predicted_trajectory_y": pa.ListArray.from_arrays(
                width, pa.array(traj[..., 1].reshape(-1))
            ),
        }
    )
    with schema.atomic_path(path) as tmp:
        pq.write_table(table, tmp)


def read_av2(path: Path | str, truth: GroundTruth) -> AlignedPredictions:
    """Read a submission and align it to ``truth`` (a target = a (scenario, track)).

    Refused with one :class:`DataError` naming the first offending row, track or
    scenario: a missing column; a trajectory not of the truth's F steps; non-finite
    values; an extra scenario or track; tracks of one scenario with different mode
    counts or probabilities; probabilities not summing to 1 per scenario; a missing
    scenario or track.

    Rows equal in every column are modes like any other: a predictor that has one path
    and is asked for K modes (``constant_velocity`` at K = 6) gives K equal rows, and
    av2's reader takes them as K worlds. A row written twice by mistake shows as a track
    with more rows than its scenario's others, or as probabilities that do not sum to 1."""
    path = Path(path)
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as error:
        raise DataError(f"{path}: not a readable Parquet file ({error})") from None
    missing = [c for c in AV2_COLUMNS if c not in table.column_names]
    if missing:
        raise DataError(
            f"{path}: no column {missing[0]!r} (an AV2 submission has {list(AV2_COLUMNS)})"
        )
    scenario = [str(v) for v in table.column("scenario_id").to_pylist()]
    track = [str(v) for v in table.column("track_id").to_pylist()]
    probability = np.asarray(table.column("probability").to_pylist(), dtype=np.float64)
    xs = table.column("predicted_trajectory_x").to_pylist()
    ys = table.column("predicted_trajectory_y").to_pylist()
    steps = truth.future_steps
    targets = {(s, t): n for n, (s, t) in enumerate(zip(truth.scenario, truth.track, strict=True))}
    scenarios = set(truth.scenario)
    rows: dict[tuple[str, str], list[int]] = {}
    points = np.zeros((table.num_rows, steps, 2))
    for r in range(table.num_rows):
        where = f"{path}: row {r} (scenario {scenario[r]}, track {track[r]})"
        if scenario[r] not in scenarios:
            raise DataError(f"{where}: scenario not in {truth.where}")
        if (scenario[r], track[r]) not in targets:
            raise DataError(f"{where}: track not a target of its scenario in {truth.where}")
        x, y = xs[r], ys[r]
        if x is None or y is None or len(x) != steps or len(y) != steps:
            got = [None if v is None else len(v) for v in (x, y)]
            raise DataError(f"{where}: trajectory of {got} x / y values, expected {steps} each")
        points[r] = np.stack([np.asarray(x, np.float64), np.asarray(y, np.float64)], axis=-1)
        if not np.all(np.isfinite(points[r])) or not np.isfinite(probability[r]):
            raise DataError(f"{where}: non-finite coordinates or probability")
        rows.setdefault((scenario[r], track[r]), []).append(r)
    traj: list[NDArrayAny | None] = [None] * len(truth)
    probs: list[NDArrayAny | None] = [None] * len(truth)
    first_track: dict[str, tuple[str, NDArrayAny]] = {}
    for (s, t), row_list in rows.items():
        members = np.asarray(row_list)
        order = members[np.argsort(-probability[members], kind="stable")]
        p = probability[order]
        if s in first_track:
            other, reference = first_track[s]
            if len(p) != len(reference) or not np.array_equal(p, reference):
                raise DataError(
                    f"{path}: scenario {s}, track {t}: {len(p)} rows with probabilities "
                    f"{p.tolist()}; track {other} of the scenario has {reference.tolist()} "
                    "(a world has one probability for all tracks)"
                )
        else:
            first_track[s] = (t, p)
            if not np.isclose(1.0, p.sum()):
                raise DataError(f"{path}: scenario {s}: probabilities sum to {p.sum()!r}, not 1")
        traj[targets[(s, t)]], probs[targets[(s, t)]] = points[order], p
    for n, value in enumerate(traj):
        if value is None:
            what = "scenario" if truth.scenario[n] not in first_track else "track"
            raise DataError(
                f"{path}: missing {what}: no rows for scenario {truth.scenario[n]}, track "
                f"{truth.track[n]} (sample {truth.sample_id[n]} of {truth.where})"
            )
    return AlignedPredictions(
        [t for t in traj if t is not None], [p for p in probs if p is not None]
    )


def score_av2(
    path: Path | str, truth: GroundTruth, ks: Sequence[int] = (1, AV2_K)
) -> dict[str, Any]:
    """Scores of an AV2 submission against ``truth``.

    ``metrics``: the single-agent ``av2_*_k`` (every target scored on its own; the
    single-agent task when each scenario has one target) for each k of ``ks`` not above
    the smallest mode count, and the multi-world ``av2_world_*_K`` over scenarios with
    all K worlds. Truth futures must be complete (AV2 scores every one of the F steps)."""
    incomplete = np.flatnonzero(~truth.mask.all(axis=1))
    if len(incomplete):
        n = int(incomplete[0])
        raise DataError(
            f"{truth.where}: sample {truth.sample_id[n]} has masked future steps; AV2 scores "
            "complete futures only"
        )
    if truth.future_steps != AV2_FUTURE_STEPS:
        note = f"the shards have {truth.future_steps} future steps (AV2: {AV2_FUTURE_STEPS})"
    else:
        note = None
    predictions = read_av2(path, truth)
    smallest = int(predictions.mode_counts.min())
    used = tuple(sorted({min(k, smallest) for k in ks}))
    single, world_groups = [], []
    names, scenario_index = np.unique(
        np.asarray(truth.scenario, dtype=object).astype(str), return_inverse=True
    )
    for rows, traj, prob in predictions.groups():
        values: dict[str, NDArrayAny] = {}
        for k in used:
            values.update(av2_single_agent_per_sample(traj, prob, truth.future[rows], k))
        single.append((rows, values))
        _, local = np.unique(scenario_index[rows], return_inverse=True)
        world_groups.append(
            av2_world_per_scenario(traj, prob, truth.future[rows], local.astype(np.int64))
        )
    per_target = scatter(single, len(truth))
    world = {
        name: np.concatenate([g[name] for g in world_groups])
        for name in (
            "av2_world_minADE",
            "av2_world_minFDE",
            "av2_world_brier_minFDE",
            "misses",
            "actors",
        )
    }
    k_world = "_".join(str(k) for k in sorted(set(predictions.mode_counts.tolist())))
    metrics = {name: float(values.mean()) for name, values in per_target.items()}
    metrics.update(
        {
            f"av2_world_minADE_{k_world}": float(world["av2_world_minADE"].mean()),
            f"av2_world_minFDE_{k_world}": float(world["av2_world_minFDE"].mean()),
            f"av2_world_MR_{k_world}": float(world["misses"].sum() / world["actors"].sum()),
            f"av2_world_brier_minFDE_{k_world}": float(world["av2_world_brier_minFDE"].mean()),
        }
    )
    counts = np.bincount(scenario_index)
    return {
        "format": "av2",
        "task": "single-agent" if counts.max() == 1 else "multi-agent",
        "num_targets": len(truth),
        "num_scenarios": len(names),
        "modes": sorted(set(predictions.mode_counts.tolist())),
        "ks": list(used),
        "metrics": metrics,
        **({"note": note} if note else {}),
        "per_target": per_target,
    }
