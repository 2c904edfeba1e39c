"""The nuScenes prediction-challenge submission: write it, read and check it, score it.

The file is a JSON list with one record per prediction-split entry::

    {"instance": <instance token>, "sample": <sample token>,
     "prediction": [K][12][2] (global frame, metres), "probabilities": [K]}

with K <= 25 (the devkit's ``MAX_NUMBER_OF_MODES``); the devkit's
``nuscenes.eval.prediction.data_classes.Prediction.deserialize`` reads each record and
``compute_metrics`` scores the list. Scoring here uses :mod:`trajbench.eval.metrics`
(the devkit's conventions) against the shards' ground truth: the devkit's MinADEK,
MinFDEK and MissRateTopK_2 at k = 1, 5, 10 (``minADE_k``, ``minFDE_k``,
``MR_nuscenes_k``), plus the endpoint miss rate and brier-minFDE under their own names.
The devkit scores k > K at K modes; here only k <= the smallest K in the file is
reported, so no value is shown under a k it was not computed at.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trajbench import schema
from trajbench.core.arrays import NDArrayAny
from trajbench.core.errors import DataError
from trajbench.eval.metrics import compute_per_sample_metrics
from trajbench.eval.submission.records import AlignedPredictions, scatter
from trajbench.eval.submission.truth import GroundTruth

NUSCENES_MAX_MODES = 25
NUSCENES_FUTURE_STEPS = 12
NUSCENES_KS = (1, 5, 10)
_KEYS = ("instance", "sample", "prediction", "probabilities")


def nuscenes_records(
    instance: Sequence[str], sample: Sequence[str], trajectories: Any, probabilities: Any
) -> list[dict[str, Any]]:
    """Records of global trajectories [N, K, F, 2] and probabilities [N, K]."""
    traj = np.asarray(trajectories, np.float64)
    probs = np.asarray(probabilities, np.float64)
    return [
        {
            "instance": str(i),
            "sample": str(s),
            "prediction": t.tolist(),
            "probabilities": p.tolist(),
        }
        for i, s, t, p in zip(instance, sample, traj, probs, strict=True)
    ]


def write_nuscenes(path: Path | str, records: list[dict[str, Any]]) -> None:
    """The records as one JSON list, atomically; a non-finite number is refused."""
    path = Path(path)
    try:
        text = json.dumps(records, allow_nan=False)
    except ValueError:
        raise DataError(f"{path}: refusing to write non-finite coordinates") from None
    schema.atomic_write_bytes(path, text.encode())


def read_nuscenes(path: Path | str, truth: GroundTruth) -> AlignedPredictions:
    """Read a challenge JSON and align it to ``truth``; refuse (one :class:`DataError`
    naming the first offending record) a record that is not a valid prediction, more
    than 25 modes, a trajectory not [K][F][2] with F the truth's, non-finite values,
    negative probabilities, a duplicated, extra or missing (instance, sample) entry."""
    path = Path(path)
    data = schema.read_json(path, "nuScenes submission")
    if not isinstance(data, list):
        raise DataError(f"{path}: a nuScenes submission is a JSON list of records")
    index = {(i, s): n for n, (i, s) in enumerate(zip(truth.instance, truth.sample, strict=True))}
    steps = truth.future_steps
    traj: list[NDArrayAny | None] = [None] * len(truth)
    probs: list[NDArrayAny | None] = [None] * len(truth)
    seen: dict[tuple[str, str], int] = {}
    for number, record in enumerate(data):
        where = f"{path}: record {number}"
        if not isinstance(record, dict) or any(key not in record for key in _KEYS):
            raise DataError(f"{where}: not an object with keys {list(_KEYS)}")
        instance, sample = record["instance"], record["sample"]
        if not isinstance(instance, str) or not isinstance(sample, str):
            raise DataError(f"{where}: instance and sample must be token strings")
        where = f"{where} ({instance}_{sample})"
        key = (instance, sample)
        if key in seen:
            raise DataError(f"{where}: duplicated (first at record {seen[key]})")
        seen[key] = number
        if key not in index:
            raise DataError(f"{where}: not an entry of {truth.where}")
        prediction = _numbers(record["prediction"], where, "prediction")
        probability = _numbers(record["probabilities"], where, "probabilities")
        if prediction.ndim != 3 or prediction.shape[1:] != (steps, 2) or len(prediction) == 0:
            raise DataError(
                f"{where}: prediction has shape {list(prediction.shape)}, expected [K][{steps}][2]"
            )
        if len(prediction) > NUSCENES_MAX_MODES:
            raise DataError(
                f"{where}: {len(prediction)} modes, the challenge allows {NUSCENES_MAX_MODES}"
            )
        if probability.shape != (len(prediction),):
            raise DataError(
                f"{where}: {probability.size} probabilities for {len(prediction)} modes"
            )
        if not np.all(np.isfinite(prediction)) or not np.all(np.isfinite(probability)):
            raise DataError(f"{where}: non-finite coordinates or probabilities")
        if np.any(probability < 0):
            raise DataError(f"{where}: negative probabilities")
        traj[index[key]], probs[index[key]] = prediction, probability
    for n, value in enumerate(traj):
        if value is None:
            raise DataError(
                f"{path}: no record for {truth.instance[n]}_{truth.sample[n]} "
                f"(sample {truth.sample_id[n]} of {truth.where})"
            )
    return AlignedPredictions(
        [t for t in traj if t is not None], [p for p in probs if p is not None]
    )


def _numbers(value: Any, where: str, name: str) -> NDArrayAny:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{where}: {name} is not a regular array of numbers") from None
    return array


def score_nuscenes(
    path: Path | str, truth: GroundTruth, ks: Sequence[int] = NUSCENES_KS
) -> dict[str, Any]:
    """Scores of a challenge JSON against ``truth``: dataset means and per-target values.

    ``metrics``: ``{name}_{k}`` of :data:`trajbench.eval.metrics.METRIC_NAMES` for each k
    of ``ks`` not above the file's smallest mode count (a plain mean over targets, the
    devkit's ``RowMean``)."""
    predictions = read_nuscenes(path, truth)
    smallest = int(predictions.mode_counts.min())
    used = tuple(k for k in ks if k <= smallest)
    groups = []
    for rows, traj, prob in predictions.groups():
        values = compute_per_sample_metrics(
            traj, prob, truth.future[rows], truth.mask[rows], ks=used
        )
        groups.append((rows, values))
    per_target = scatter(groups, len(truth))
    return {
        "format": "nuscenes",
        "num_targets": len(truth),
        "modes": sorted(set(predictions.mode_counts.tolist())),
        "ks": list(used),
        "ks_left_out": [k for k in ks if k not in used],
        "metrics": {name: float(values.mean()) for name, values in per_target.items()},
        "per_target": per_target,
    }
