"""Qualitative scenes: what :func:`~trajbench.report.figures.sample_figure` draws, read
from a run directory (its ``config.json`` and ``predictions_<split>.parquet``) and the
shards the run was evaluated on.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from trajbench.core.errors import ConfigError, DataError
from trajbench.core.geometry import to_global
from trajbench.eval.run_record import RunRecord
from trajbench.report.figures import SampleScene


def run_record(run_dir: Path | str) -> dict[str, Any]:
    """A run directory's ``config.json`` (written by :func:`trajbench.harness.experiment.train`) as
    its JSON object, read through :meth:`RunRecord.read <trajbench.eval.run_record.RunRecord.read>`
    (a :class:`~trajbench.core.errors.DataError` when the directory has none or it is not JSON;
    a section the file lacks is empty)."""
    return RunRecord.read(run_dir).to_dict()


def qualitative_scenes(
    run_dir: Path | str,
    split: str,
    samples: int,
    seed: int = 0,
    frame: str = "agent",
    shards: Path | str | None = None,
) -> list[SampleScene]:
    """Scenes for :func:`sample_figure` from a run's ``predictions_<split>.parquet``.

    ``samples`` samples of the split are drawn with ``numpy.random.default_rng(seed)``
    (in split order; all of them when the split is smaller). ``frame`` = ``agent``
    (the target at the origin heading along +y) or ``global`` (map coordinates, via
    ``global = R(-rotation) @ local + origin``).
    """
    from trajbench.data import ShardDataset  # here, not above: it imports torch

    if samples < 1:
        raise ConfigError(f"--samples must be >= 1, got {samples}")
    if frame not in ("agent", "global"):
        raise ConfigError(f"--frame must be agent or global, got {frame!r}")
    run_dir = Path(run_dir)
    record = RunRecord.read(run_dir)
    path = run_dir / f"predictions_{split}.parquet"
    if not path.is_file():
        raise DataError(f"{path} not found: evaluate the run on {split!r} first")
    table = pq.read_table(path).to_pandas()
    root = Path(shards) if shards is not None else Path(record.setting("shards"))
    dataset = ShardDataset(root, split)
    by_id = {str(s["sample_id"]): s for s in dataset.samples}
    ids = list(dict.fromkeys(table["sample_id"]))
    missing = [i for i in ids if i not in by_id]
    if missing:
        raise DataError(
            f"{path}: {len(missing)} predicted samples are not in {root}/{split} "
            f"(first: {missing[0]}); pass the shard folder the run was evaluated on"
        )
    chosen = sorted(
        np.random.default_rng(seed).choice(len(ids), size=min(samples, len(ids)), replace=False)
    )
    column = "trajectory" if frame == "agent" else "trajectory_global"
    commit = "?" if record.git_commit is None else record.git_commit
    run = record.run
    scenes = []
    for index in chosen:
        sample_id = ids[int(index)]
        sample = by_id[sample_id]
        rows = table[table["sample_id"] == sample_id].sort_values("mode")
        predictions = np.stack([np.asarray(t, np.float64).reshape(-1, 2) for t in rows[column]])
        probabilities = rows["probability"].to_numpy(np.float64)
        origin, rotation = (sample["origin_x"], sample["origin_y"]), float(sample["rotation"])

        def place(
            points: np.ndarray, origin: Any = origin, rotation: float = rotation
        ) -> np.ndarray:
            points = np.asarray(points, np.float64)
            return points if frame == "agent" else to_global(points, origin, rotation)

        lanes = [
            place(p[m])
            for p, m in zip(sample["lane_points"], sample["lane_point_mask"], strict=True)
            if m.sum() >= 2
        ]
        neighbors = [
            place(h[m])
            for h, m in zip(
                sample["neighbor_history"], sample["neighbor_history_mask"], strict=True
            )
            if m.any()
        ]
        history = place(sample["target_history"][sample["target_history_mask"]])
        future = place(sample["target_future"][sample["target_future_mask"]])
        title = (
            f"{sample_id} | {run.get('model', '?')} {run.get('variant', '')} K={len(probabilities)} | "
            f"{split} | {frame} frame\n{record.data.get('source', '?')} | "
            f"{record.model.get('backbone', '?')} | preset {run.get('preset', '?')} | "
            f"seed {run.get('seed', '?')} | commit {commit}"
        )
        scenes.append(
            SampleScene(
                sample_id, lanes, history, future, predictions, probabilities, neighbors, title
            )
        )
    return scenes
