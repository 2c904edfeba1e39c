"""The files of a run's evaluation: ``predictions_<split>.parquet`` (:func:`predictions_table`),
``per_sample_<split>.parquet`` and, last as the commit point, ``metrics_<split>.json``
(:func:`run_outputs`), each written atomically by :func:`write_run_outputs`."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trajbench import schema
from trajbench.core.arrays import NDArrayAny
from trajbench.core.errors import DataError
from trajbench.data import ShardDataset
from trajbench.eval import provenance
from trajbench.eval.evaluation.loop import EvalResult
from trajbench.eval.evaluation.predict import global_trajectories
from trajbench.schema.manifest import Manifest, as_manifest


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
