"""One evaluation loop for trained models and baselines alike.

:func:`evaluate_predictor` runs any predictor (an object with
``predict(batch, num_modes) -> trajbench.interface.Prediction``: a trained model, a
baseline) over one split of a shard folder, with the given caps on agents and lane
segments per sample, and returns an :class:`EvalResult`: the dataset metrics at
k = 1 and k = K (:func:`trajbench.eval.metrics.compute_metrics`) and a per-sample table
whose column means are exactly those metrics.

Per-sample columns (pandas, index ``sample_id``, in split order), for each k in {1, K}
(``top_k`` = the k most probable modes, :mod:`trajbench.eval.metrics`):

- ``minADE_k``, ``minFDE_k``: least ADE / FDE over the top-k modes;
- ``MR_nuscenes_k``: 1.0 iff every top-k mode has a pointwise error >= 2 m at some
  step (the devkit's ``MissRateTopK_2``);
- ``MR_endpoint_k``: 1.0 iff the minFDE mode's final error > 2 m;
- ``brier_minFDE_k``: minFDE_k + (1 - p~_best)^2;

plus ``location``, ``scene_name`` (the scene the sample was cut from: the unit of the
scene-level bootstrap) and, when every location has ``maps/<location>.drivable.wkb``,
``offroad`` (the fraction of the K modes not entirely inside the drivable area) and
``gt_offroad`` (1.0 iff the ground-truth future itself leaves it: the off-road
*floor*, which an incomplete map makes non-zero).

:func:`trajbench.harness.experiment.evaluate` evaluates a run directory with the caps
recorded in its config through :func:`evaluate_dataset` and
writes ``predictions_<split>.parquet``, ``per_sample_<split>.parquet`` and (last, as the
commit point) ``metrics_<split>.json``, each atomically with :func:`write_run_outputs`.
Before predicting it checks that the shards match the run's (frame, lane segment
points, history / future steps, schema version: :func:`check_shards_match`) and
refuses a mismatch. (:func:`trajbench.harness.experiment.evaluate` lives in the harness layer,
since it rebuilds models from checkpoints; this module stays below it.)
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch import nn

from trajbench import schema
from trajbench.core.arrays import NDArrayAny
from trajbench.core.errors import ConfigError, DataError, TrajbenchError
from trajbench.core.geometry import to_global_batch
from trajbench.data import ShardDataset
from trajbench.eval import provenance
from trajbench.eval.metrics import offroad_rate
from trajbench.eval.split_metrics import PER_SAMPLE_METRICS as PER_SAMPLE_METRICS
from trajbench.eval.split_metrics import has_ground_truth, split_metrics
from trajbench.schema.manifest import Manifest, as_manifest


@dataclass
class EvalResult:
    """What one evaluation gives.

    ``metrics``: dataset means of :func:`~trajbench.eval.split_metrics.split_metrics`
    (``{name}_{k}``, k in ``ks``). ``per_sample``: one row per sample (``sample_id``),
    the same columns plus ``location``, ``scene_name`` and, when maps exist, ``offroad`` /
    ``gt_offroad``.
    ``offroad``: the summary of :func:`offroad_summary`. ``trajectories`` [N, K, F, 2]
    (batch frame) and ``probabilities`` [N, K] as predicted (not re-ranked).
    """

    split: str
    k: int
    ks: tuple[int, ...]
    max_agents: int
    max_lanes: int
    metrics: dict[str, float]
    per_sample: pd.DataFrame
    offroad: dict[str, Any]
    trajectories: NDArrayAny = field(repr=False)
    probabilities: NDArrayAny = field(repr=False)
    dataset: ShardDataset = field(repr=False)

    @property
    def num_samples(self) -> int:
        return int(len(self.per_sample))


# --------------------------------------------------------------------------- predict


def predict_dataset(
    predictor: Any, dataset: ShardDataset, k: int, batch_size: int, device: torch.device | str
) -> tuple[NDArrayAny, NDArrayAny]:
    """``predictor.predict`` over the dataset in order: trajectories [N, K, F, 2]
    (float64, batch frame) and probabilities [N, K].

    An ``nn.Module`` is put in eval mode for the pass and left in the mode it was in;
    batches are moved to ``device``. Gradients are off."""
    module = predictor if isinstance(predictor, nn.Module) else None
    was_training = module.training if module is not None else False
    if module is not None:
        module.eval()
    trajectories, probabilities = [], []
    try:
        with torch.no_grad():
            for batch in dataset.batches(batch_size):
                prediction = predictor.predict(batch.to(device), k)
                trajectories.append(prediction.trajectories.detach().double().cpu().numpy())
                probabilities.append(prediction.probabilities.detach().double().cpu().numpy())
    finally:
        if module is not None:
            module.train(was_training)
    traj, prob = np.concatenate(trajectories), np.concatenate(probabilities)
    if traj.shape[:2] != prob.shape or traj.shape[0] != len(dataset) or traj.shape[-1] != 2:
        raise TrajbenchError(
            f"{_name(predictor)} predicted trajectories {traj.shape} / probabilities "
            f"{prob.shape} for {len(dataset)} samples; expected [N, K, F, 2] / [N, K]"
        )
    if traj.shape[1] != k:
        raise TrajbenchError(f"{_name(predictor)} predicted {traj.shape[1]} modes, asked for {k}")
    return traj, prob


def _name(predictor: Any) -> str:
    return str(getattr(predictor, "name", type(predictor).__name__))


def targets(dataset: ShardDataset) -> tuple[NDArrayAny, NDArrayAny]:
    """Ground-truth futures [N, F, 2] (float64, batch frame) and masks [N, F]."""
    future = np.stack([np.asarray(s["target_future"], np.float64) for s in dataset.samples])
    mask = np.stack([np.asarray(s["target_future_mask"], bool) for s in dataset.samples])
    return future, mask


def global_trajectories(dataset: ShardDataset, trajectories: NDArrayAny) -> NDArrayAny:
    """Batch-frame [N, M, F, 2] -> global (float64), sample i by its own frame:
    ``g_i = R(-rotation_i) @ x_i + origin_i``, all samples at once
    (:func:`trajbench.core.geometry.to_global_batch`)."""
    samples = dataset.samples
    origin = np.array([(s["origin_x"], s["origin_y"]) for s in samples], np.float64)
    rotation = np.array([s["rotation"] for s in samples], np.float64)
    return to_global_batch(trajectories, origin, rotation)


# --------------------------------------------------------------------------- off-road


def _hold_last_valid(future: NDArrayAny, mask: NDArrayAny) -> NDArrayAny:
    """Invalid steps replaced by the nearest earlier valid point (the first valid one
    before it), so that a path through [F] points follows the valid points only."""
    steps = np.arange(mask.shape[1])
    last = np.maximum.accumulate(np.where(mask, steps, -1), axis=1)
    first = np.argmax(mask, axis=1)
    index = np.where(last >= 0, last, first[:, None])
    return np.take_along_axis(future, index[:, :, None], axis=1)


def offroad_summary(
    root: Path, dataset: ShardDataset, global_traj: NDArrayAny
) -> tuple[dict[str, Any], NDArrayAny | None, NDArrayAny | None]:
    """(summary, per-sample predicted off-road [N], per-sample ground-truth off-road [N]).

    Predicted: :func:`trajbench.eval.metrics.offroad_rate`, the fraction of a sample's K modes
    not entirely inside ``maps/<its location>.drivable.wkb``. Floor: the same check on the
    ground-truth future (valid steps only), 1.0 when the true path leaves the area.
    The summary has ``offroad_rate`` / ``offroad_floor`` (means over samples) and their
    ``_per_location`` means; without a map for every location, ``offroad_rate`` is None
    with an ``offroad_note`` saying why, and both arrays are None.
    """
    locations = [str(s["location"]) for s in dataset.samples]
    names = sorted(set(locations))
    missing = [loc for loc in names if not (root / "maps" / f"{loc}.drivable.wkb").is_file()]
    if missing:
        return (
            {
                "offroad_rate": None,
                "offroad_floor": None,
                "offroad_note": f"not available: no drivable-area map for {missing} in {root / 'maps'}",
            },
            None,
            None,
        )
    from shapely import wkb

    geometries = {}
    for loc in names:
        path = root / "maps" / f"{loc}.drivable.wkb"
        try:
            geometries[loc] = wkb.loads(path.read_bytes())
        except Exception as error:  # a foreign or truncated file: name it
            raise DataError(f"{path}: not a readable WKB geometry ({error})") from None
    predicted = np.asarray(offroad_rate(global_traj, geometries, locations=locations), np.float64)
    future, mask = targets(dataset)
    truth = global_trajectories(dataset, _hold_last_valid(future, mask)[:, None])
    floor = np.asarray(offroad_rate(truth, geometries, locations=locations), np.float64)
    where = np.array(locations)
    summary = {
        "offroad_rate": float(predicted.mean()),
        "offroad_rate_per_location": {loc: float(predicted[where == loc].mean()) for loc in names},
        "offroad_floor": float(floor.mean()),
        "offroad_floor_per_location": {loc: float(floor[where == loc].mean()) for loc in names},
        "offroad_floor_note": (
            "offroad_floor: fraction of ground-truth futures not entirely inside the "
            "drivable area (an incomplete map makes true paths 'off-road' too)"
        ),
        "offroad_maps": {loc: str(root / "maps" / f"{loc}.drivable.wkb") for loc in names},
    }
    return summary, predicted, floor


# --------------------------------------------------------------------------- the loop


def evaluate_dataset(
    predictor: Any,
    dataset: ShardDataset,
    k: int,
    batch_size: int = 64,
    device: torch.device | str = "cpu",
    offroad: bool = True,
) -> EvalResult:
    """The loop on an already built dataset (its caps are the evaluation's caps)."""
    if int(k) < 1:
        raise ConfigError(f"k must be >= 1, got {k}")
    traj, prob = predict_dataset(predictor, dataset, int(k), batch_size, device)
    future, mask = targets(dataset)
    ks = tuple(sorted({1, int(k)}))
    per_sample, note = split_metrics(traj, prob, future, mask, ks, dataset.grid)
    # the dataset value is the plain mean of the per-sample one (= compute_metrics)
    metrics = {n: float(np.mean(v)) for n, v in per_sample.items()}
    columns: dict[str, Any] = {
        "location": [str(s["location"]) for s in dataset.samples],
        "scene_name": [str(s["scene_name"]) for s in dataset.samples],
    }
    columns.update(per_sample)
    summary: dict[str, Any] = {}
    if offroad:
        summary, predicted, floor = offroad_summary(
            dataset.root, dataset, global_trajectories(dataset, traj)
        )
        if predicted is not None and floor is not None:
            columns["offroad"] = predicted
            columns.update({"gt_offroad": floor} if has_ground_truth(mask) else {})
    if note:  # a split without ground truth has no off-road floor either
        keep = has_ground_truth(mask)
        summary = {n: v for n, v in summary.items() if keep or "floor" not in n}
        summary["metrics_note"] = note
    index = pd.Index([str(s["sample_id"]) for s in dataset.samples], name="sample_id")
    if index.has_duplicates:
        dup = index[index.duplicated()][0]
        raise DataError(f"{dataset.root}/{dataset.split}: sample {dup!r} appears more than once")
    return EvalResult(
        split=dataset.split,
        k=int(k),
        ks=ks,
        max_agents=dataset.max_agents,
        max_lanes=dataset.max_lanes,
        metrics=metrics,
        per_sample=pd.DataFrame(columns, index=index),
        offroad=summary,
        trajectories=traj,
        probabilities=prob,
        dataset=dataset,
    )


def evaluate_predictor(
    predictor: Any,
    shards: Path | str,
    split: str,
    k: int,
    *,
    max_agents: int,
    max_lanes: int,
    batch_size: int = 64,
    device: torch.device | str = "cpu",
    offroad: bool = True,
) -> EvalResult:
    """Evaluate ``predictor`` on ``shards``/``split`` with K modes and the given caps
    (``max_agents`` agents incl. the target and ``max_lanes`` lane segments per sample,
    nearest first: pass the same caps to every predictor of one table)."""
    if max_agents < 1 or max_lanes < 1:
        raise ConfigError(f"max_agents and max_lanes must be >= 1, got {max_agents}, {max_lanes}")
    dataset = ShardDataset(Path(shards), split, max_agents, max_lanes)
    return evaluate_dataset(predictor, dataset, k, batch_size, device, offroad)


# --------------------------------------------------------------------------- files


def write_parquet(table: Any, path: Path) -> None:
    """An Arrow table (or a pandas frame) to ``path``, zstd, atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    if isinstance(table, pd.DataFrame):
        table = pa.Table.from_pandas(table, preserve_index=True)
    with schema.atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def read_per_sample(path: Path | str) -> pd.DataFrame:
    """A ``per_sample_<split>.parquet`` back as a frame indexed by ``sample_id``."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: no per-sample metrics (evaluate the run again)")
    try:
        frame = pd.read_parquet(path)
    except Exception as error:  # truncated or foreign
        raise DataError(f"{path}: cannot read per-sample metrics ({error})") from None
    if frame.index.name != "sample_id":
        if "sample_id" not in frame.columns:
            raise DataError(f"{path}: no sample_id column")
        frame = frame.set_index("sample_id")
    return frame


def predictions_table(
    dataset: ShardDataset, traj: NDArrayAny, prob: NDArrayAny
) -> tuple[Any, NDArrayAny]:
    """Rows (sample, mode) with modes ranked by probability (mode 0 = most probable);
    also returns the ranked global trajectories [N, K, F, 2]."""
    import pyarrow as pa

    n, k, f, _ = traj.shape
    ranked = np.argsort(-prob, axis=1, kind="stable")
    traj = np.take_along_axis(traj, ranked[:, :, None, None], axis=1)
    prob = np.take_along_axis(prob, ranked, axis=1)
    global_traj = global_trajectories(dataset, traj)
    ids = [str(s["sample_id"]) for s in dataset.samples]
    width = f * 2
    offsets = pa.array(np.arange(0, n * k * width + 1, width, dtype=np.int32))
    return pa.table(
        {
            "sample_id": pa.array([i for i in ids for _ in range(k)], pa.string()),
            "mode": pa.array(np.tile(np.arange(k, dtype=np.int16), n)),
            "probability": pa.array(prob.reshape(-1).astype(np.float32)),
            "trajectory": pa.ListArray.from_arrays(
                offsets, pa.array(traj.reshape(-1).astype(np.float32))
            ),
            "trajectory_global": pa.ListArray.from_arrays(
                offsets, pa.array(global_traj.reshape(-1))
            ),
        }
    ), global_traj


def available_splits(manifest: Manifest | Mapping[str, Any], root: Path) -> list[str]:
    """The splits a manifest (typed, or its parsed JSON) lists, else the split folders
    under ``root`` (:meth:`trajbench.schema.manifest.Manifest.split_names`)."""
    return as_manifest(manifest, root).split_names(root)


def json_ready(value: Any) -> Any:
    """Plain JSON values (tuples -> lists, numpy scalars -> python)."""
    return json.loads(
        json.dumps(value, default=lambda v: v.item() if hasattr(v, "item") else str(v))
    )


def run_outputs(
    result: EvalResult, root: Path, run_dir: Path, extra_provenance: Mapping[str, Any]
) -> dict[str, Any]:
    """The ``metrics_<split>.json`` content for a run's evaluation."""
    source = provenance.data_source(root)
    return {
        "split": result.split,
        "num_samples": result.num_samples,
        "k": result.k,
        "metrics": result.metrics,
        **(result.offroad or {"offroad_rate": None, "offroad_note": "not computed"}),
        "caps": {"max_agents": result.max_agents, "max_lanes": result.max_lanes},
        "per_sample_file": f"per_sample_{result.split}.parquet",
        "provenance": {
            "data_source": source.label,
            "shards": str(root.resolve()),
            "manifest": json_ready(schema.read_manifest(root)),
            **json_ready(dict(extra_provenance)),
            "commit": provenance.git_commit(),
            "run_dir": str(run_dir.resolve()),
            "date": provenance.utc_now(),
        },
    }


def write_run_outputs(
    run_dir: Path, result: EvalResult, output: Mapping[str, Any], suffix: str = ""
) -> None:
    """``predictions_<split><suffix>.parquet``, ``per_sample_<split><suffix>.parquet``,
    then (the commit point) ``metrics_<split><suffix>.json`` in ``run_dir``, each
    atomically (``suffix`` e.g. ``_best``: one set of files per checkpoint)."""
    table, _ = predictions_table(result.dataset, result.trajectories, result.probabilities)
    write_parquet(table, run_dir / f"predictions_{result.split}{suffix}.parquet")
    write_parquet(result.per_sample, run_dir / f"per_sample_{result.split}{suffix}.parquet")
    schema.atomic_write_json(run_dir / f"metrics_{result.split}{suffix}.json", dict(output))


# --------------------------------------------------------------------------- shard checks

SHARD_PROPERTIES = (
    "schema_version",
    "frame",
    "lane_segment_points",
    "history_steps",
    "future_steps",
    "time_step_s",
)


def shard_properties(manifest: Mapping[str, Any]) -> dict[str, Any]:
    """What a model depends on in a shard folder, from its manifest (None = not recorded):
    schema version, frame (``config.frame``), lane segment points, history / future steps
    and the step in seconds (the time grid; a 1.0 manifest is on the nuScenes grid)."""
    config = manifest.get("config")
    config = config if isinstance(config, Mapping) else {}
    grid = manifest.get("time_grid")
    # a manifest without a time grid (schema 1.0, hand-written ones) is on the nuScenes grid
    nuscenes = schema.NUSCENES_GRID
    recorded = grid if isinstance(grid, Mapping) else nuscenes.to_json()
    return {
        "time_step_s": recorded.get("step_s"),
        "schema_version": manifest.get("schema_version"),
        "frame": config.get("frame", manifest.get("frame")),
        "lane_segment_points": manifest.get("lane_segment_points"),
        "history_steps": manifest.get("history_steps", recorded.get("history_steps")),
        "future_steps": manifest.get("future_steps", recorded.get("future_steps")),
    }


def check_shards_match(
    run_dir: Path,
    record: Mapping[str, Any],
    root: Path,
    manifest: Mapping[str, Any],
    dataset: ShardDataset,
) -> None:
    """Raise :class:`DataError` (one line naming both folders) when the shards differ
    from the run's in frame, lane segment points, history / future steps or schema
    version. Compared: the manifest recorded in the run's config.json (and its recorded
    lane segment points) against ``root``'s manifest and the shards' own metadata and
    ``frame`` column. A property recorded on one side only is not compared."""
    data = record.get("data") if isinstance(record.get("data"), Mapping) else {}
    assert isinstance(data, Mapping)
    recorded_manifest = data.get("manifest")
    run_side = shard_properties(recorded_manifest if isinstance(recorded_manifest, Mapping) else {})
    if run_side["lane_segment_points"] is None and data.get("lane_segment_points") is not None:
        run_side["lane_segment_points"] = data["lane_segment_points"]
    here = shard_properties(manifest)
    # what the shards themselves record (their file metadata) fills what the manifest lacks
    for name, value in (
        ("schema_version", schema.SCHEMA_VERSION),
        ("history_steps", dataset.grid.history_steps),
        ("future_steps", dataset.grid.future_steps),
        ("time_step_s", dataset.grid.step_s),
    ):
        if here[name] is None:
            here[name] = value
    frames = sorted({str(s.get("frame")) for s in dataset.samples if s.get("frame") is not None})
    if here["frame"] is None and len(frames) == 1:
        here["frame"] = frames[0]
    problems = []
    if len(frames) > 1:
        problems.append(f"frame: the shards mix {frames}")
    elif frames and here["frame"] is not None and frames[0] != here["frame"]:
        problems.append(f"frame: rows say {frames[0]!r}, the manifest {here['frame']!r}")
    listed = here["lane_segment_points"]
    if listed is not None and int(listed) != int(dataset.lane_segment_points):
        problems.append(
            f"lane_segment_points: shard files {dataset.lane_segment_points}, manifest {listed}"
        )
    here["lane_segment_points"] = int(dataset.lane_segment_points)
    for name in SHARD_PROPERTIES:
        ours, theirs = here[name], run_side[name]
        if ours is not None and theirs is not None and str(ours) != str(theirs):
            problems.append(f"{name} {ours!r} here, {theirs!r} in the run")
    if problems:
        trained_on = data.get("shards") or record.get("run", {}).get("shards", "?")
        raise DataError(
            f"shards {root} do not match run {run_dir} (trained on {trained_on}): "
            + "; ".join(problems)
        )


# --------------------------------------------------------------------------- seeds


def per_sample_matrix(
    frames: Sequence[pd.DataFrame],
    column: str,
    where: str = "per-sample metrics",
    order: pd.Index | None = None,
) -> NDArrayAny:
    """Stack one column of several per-sample frames (one per seed) into [S, N], rows in
    the given order, columns in ``order`` (default: the first frame's sample order).
    Every frame must hold the same samples."""
    if not frames:
        raise ValueError("per_sample_matrix needs at least one frame")
    if order is None:
        order = frames[0].index
    rows = []
    for frame in frames:
        if column not in frame.columns:
            raise DataError(f"{where}: no column {column!r} (have {sorted(frame.columns)})")
        if len(frame.index) != len(order) or not frame.index.isin(order).all():
            raise DataError(f"{where}: the runs were evaluated on different samples")
        rows.append(frame[column].reindex(order).to_numpy(np.float64))
    return np.stack(rows)
