"""A run's predictions as a benchmark's submission file.

An evaluated run directory (a trained run, or a baseline's ``evaluate --baseline``
output) holds ``predictions_<split>.parquet`` (one row per sample and mode:
``sample_id``, ``mode``, ``probability``, ``trajectory_global`` [F*2]) and
``metrics_<split>.json`` (whose provenance names the shard folder). :func:`export_run`
joins the predictions to the shards' targets (:class:`GroundTruth`) by ``sample_id``
and writes the chosen format. F comes from the predictions and the shards; the format
fixes what it must be (nuScenes: 12 steps at 2 Hz, AV2: 60 at 10 Hz).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from trajbench import schema
from trajbench.core.arrays import NDArrayAny
from trajbench.core.errors import ConfigError, DataError
from trajbench.eval.av2_metrics import AV2_FUTURE_STEPS
from trajbench.eval.submission.av2 import write_av2
from trajbench.eval.submission.nuscenes import (
    NUSCENES_FUTURE_STEPS,
    NUSCENES_MAX_MODES,
    nuscenes_records,
    write_nuscenes,
)
from trajbench.eval.submission.truth import GroundTruth

FORMATS = ("nuscenes", "av2")
FUTURE_STEPS_OF_FORMAT = {"nuscenes": NUSCENES_FUTURE_STEPS, "av2": AV2_FUTURE_STEPS}
PREDICTION_COLUMNS = ("sample_id", "mode", "probability", "trajectory_global")


def read_predictions(path: Path | str) -> tuple[list[str], NDArrayAny, NDArrayAny]:
    """``predictions_<split>.parquet`` -> (sample ids [N], global trajectories
    [N, K, F, 2], probabilities [N, K]), modes in the file's ``mode`` order."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: no predictions (evaluate the run or baseline first)")
    try:
        table = pq.read_table(path, columns=list(PREDICTION_COLUMNS))
    except (pa.ArrowException, OSError, ValueError) as error:
        raise DataError(f"{path}: cannot read predictions ({error})") from None
    ids = np.asarray([str(v) for v in table.column("sample_id").to_pylist()], dtype=object)
    modes = table.column("mode").to_numpy().astype(np.int64)
    probability = table.column("probability").to_numpy().astype(np.float64)
    flat = table.column("trajectory_global").combine_chunks()
    lengths = flat.value_lengths().to_numpy(zero_copy_only=False)
    if len(lengths) == 0 or len(set(lengths.tolist())) != 1 or lengths[0] % 2:
        raise DataError(f"{path}: trajectory_global rows differ in length or are empty")
    steps = int(lengths[0]) // 2
    values = flat.flatten().to_numpy(zero_copy_only=False).astype(np.float64)
    first: dict[str, int] = {}  # sample -> its position, in the file's order
    for sample_id in ids:
        first.setdefault(str(sample_id), len(first))
    sample_ids = list(first)
    counts = np.bincount([first[str(i)] for i in ids], minlength=len(sample_ids))
    if len(set(counts.tolist())) != 1:
        raise DataError(f"{path}: samples have different numbers of modes {sorted(set(counts))}")
    k = int(counts[0])
    rows = np.lexsort((modes, [first[str(i)] for i in ids]))
    traj = values.reshape(len(ids), steps, 2)[rows].reshape(len(sample_ids), k, steps, 2)
    probs = probability[rows].reshape(len(sample_ids), k)
    return sample_ids, traj, probs


def align(
    truth: GroundTruth,
    sample_ids: list[str],
    trajectories: NDArrayAny,
    probabilities: NDArrayAny,
    where: str,
) -> tuple[NDArrayAny, NDArrayAny]:
    """Predictions in the truth's sample order; every target predicted, nothing else."""
    position = {s: n for n, s in enumerate(sample_ids)}
    known = set(truth.sample_id)
    extra = [s for s in sample_ids if s not in known]
    if extra:
        raise DataError(f"{where}: sample {extra[0]} is not in {truth.where}")
    missing = [s for s in truth.sample_id if s not in position]
    if missing:
        raise DataError(f"{where}: no prediction for sample {missing[0]} of {truth.where}")
    rows = np.array([position[s] for s in truth.sample_id])
    return trajectories[rows], probabilities[rows]


def export_arrays(
    fmt: str,
    out: Path | str,
    truth: GroundTruth,
    trajectories: NDArrayAny,
    probabilities: NDArrayAny,
) -> dict[str, Any]:
    """Write global trajectories [N, K, F, 2] and probabilities [N, K], in the truth's
    order, as a ``fmt`` submission; returns a summary."""
    if fmt not in FORMATS:
        raise ConfigError(f"unknown format {fmt!r}; known: {', '.join(FORMATS)}")
    steps = trajectories.shape[2]
    wanted = FUTURE_STEPS_OF_FORMAT[fmt]
    if steps != wanted or truth.future_steps != steps:
        raise DataError(
            f"{truth.where}: {fmt} submissions hold {wanted} future steps; the predictions "
            f"have {steps}, the shards {truth.future_steps}"
        )
    k = trajectories.shape[1]
    if fmt == "nuscenes":
        if k > NUSCENES_MAX_MODES:
            raise DataError(
                f"{truth.where}: {k} modes, the nuScenes challenge allows {NUSCENES_MAX_MODES}"
            )
        write_nuscenes(
            out, nuscenes_records(truth.instance, truth.sample, trajectories, probabilities)
        )
    else:
        write_av2(out, truth.scenario, truth.track, trajectories, probabilities)
    return {
        "format": fmt,
        "out": str(out),
        "targets": len(truth),
        "modes": k,
        "future_steps": steps,
    }


def run_files(run_dir: Path, split: str) -> tuple[Path, Path]:
    """(predictions, metrics) files of ``split`` in an evaluated run: the one place that
    knows evaluate's output names. ``predictions_<split>.parquet`` (a sweep's or a
    baseline's evaluation), else the best checkpoint's ``predictions_<split>_best.parquet``
    (``trajbench evaluate`` names its files per checkpoint)."""
    plain = run_dir / f"predictions_{split}.parquet", run_dir / f"metrics_{split}.json"
    best = run_dir / f"predictions_{split}_best.parquet", run_dir / f"metrics_{split}_best.json"
    return best if not plain[0].is_file() and best[0].is_file() else plain


def run_shards(run_dir: Path, split: str) -> Path:
    """The shard folder a run's ``metrics_<split>.json`` was evaluated on."""
    _, path = run_files(run_dir, split)
    metrics = schema.read_json(path, "run metrics")
    shards = metrics.get("provenance", {}).get("shards") if isinstance(metrics, dict) else None
    if not shards:
        raise DataError(f"{path}: no provenance.shards; pass --shards")
    return Path(shards)


def export_run(
    run_dir: Path | str, split: str, fmt: str, out: Path | str, shards: Path | str | None = None
) -> dict[str, Any]:
    """``run_dir``'s predictions of ``split`` as a ``fmt`` submission at ``out``."""
    run_dir = Path(run_dir)
    if fmt not in FORMATS:
        raise ConfigError(f"unknown format {fmt!r}; known: {', '.join(FORMATS)}")
    path, _ = run_files(run_dir, split)
    sample_ids, traj, probs = read_predictions(path)
    root = Path(shards) if shards is not None else run_shards(run_dir, split)
    truth = GroundTruth.from_shards(root, split)
    traj, probs = align(truth, sample_ids, traj, probs, str(path))
    return export_arrays(fmt, out, truth, traj, probs)
