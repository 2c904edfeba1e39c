"""Qualitative scenes: what :func:`~trajbench.report.figures.sample_figure` draws, read
from a run directory (its ``config.json`` and ``predictions_<split>.parquet``) and the
shards the run was evaluated on.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from trajbench.core.errors import ConfigError, DataError
from trajbench.core.geometry import to_global, to_local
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
    checkpoint: str = "best",
    sample_ids: Sequence[str] | None = None,
) -> list[SampleScene]:
    """Scenes for :func:`sample_figure` from a run's predictions of ``checkpoint``
    (:func:`predictions_path`).

    ``samples`` samples of the split are drawn with ``numpy.random.default_rng(seed)``
    (in split order; all of them when the split is smaller), unless ``sample_ids`` names
    them (``plot --sample ID``; an id without predictions is a DataError). ``frame`` = ``agent``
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
    path = predictions_path(run_dir, split, checkpoint)
    if path is None:
        raise DataError(
            f"{run_dir}: no predictions of checkpoint {checkpoint} on {split!r}; run "
            f"trajbench evaluate --run {run_dir} --split {split} --checkpoint {checkpoint}"
        )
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
    if sample_ids:
        unknown = [i for i in sample_ids if i not in set(ids)]
        if unknown:
            raise DataError(
                f"{path}: no predictions for sample {unknown[0]!r} (ids look like {ids[0]!r}; "
                "trajbench inspect lists a split's samples)"
            )
        chosen = [ids.index(i) for i in dict.fromkeys(sample_ids)]
    else:
        chosen = sorted(
            np.random.default_rng(seed).choice(len(ids), size=min(samples, len(ids)), replace=False)
        )
    column = "trajectory" if frame == "agent" else "trajectory_global"
    model = str(record.setting("model", "?"))
    if model == "trajllm":
        model = f"Traj-LLM {record.setting('variant', '')}".strip()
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
        types = [
            int(t)
            for t, m in zip(sample["neighbor_type"], sample["neighbor_history_mask"], strict=True)
            if m.any()
        ]
        history = place(sample["target_history"][sample["target_history_mask"]])
        future = place(sample["target_future"][sample["target_future_mask"]])
        title = f"{sample_id}: {model}, K={len(probabilities)}, {split}, checkpoint {checkpoint}"

        def from_global(
            points: np.ndarray, origin: Any = origin, rotation: float = rotation
        ) -> np.ndarray:
            return points if frame == "global" else to_local(points, origin, rotation)

        drivable, holes = _drivable_rings(root, str(sample["location"]), origin, from_global)
        scenes.append(
            SampleScene(
                sample_id,
                lanes,
                history,
                future,
                predictions,
                probabilities,
                neighbors,
                title,
                types,
                drivable,
                holes,
            )  # fmt: skip
        )
    return scenes


def predictions_path(run_dir: Path | str, split: str, checkpoint: str = "best") -> Path | None:
    """The run's predictions of ``checkpoint`` on ``split``: ``predictions_<split>_<checkpoint>
    .parquet`` (``trajbench evaluate``), else for ``best`` the unsuffixed
    ``predictions_<split>.parquet`` (a sweep's reported checkpoint); None when neither exists."""
    run_dir = Path(run_dir)
    named = run_dir / f"predictions_{split}{checkpoint_suffix(checkpoint)}.parquet"
    if named.is_file():
        return named
    plain = run_dir / f"predictions_{split}.parquet"
    return plain if checkpoint == "best" and plain.is_file() else None


def checkpoint_suffix(checkpoint: str) -> str:
    """``_best`` / ``_last``, or ``_<file stem>`` for a checkpoint path (``ck/step40.pt``
    -> ``_step40``): how the names of a checkpoint's evaluation files end."""
    if checkpoint in ("best", "last"):
        return f"_{checkpoint}"
    stem = Path(checkpoint).stem
    return "_" + "".join(c if c.isalnum() or c in "-_." else "-" for c in stem)


VIEW_RADIUS = 80.0  # metres of drivable area drawn around the target


def _drivable_rings(
    root: Path, location: str, origin: Any, from_global: Any
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The drivable area of ``maps/<location>.drivable.wkb`` within :data:`VIEW_RADIUS` of
    the target (global ``origin``), as exterior and interior rings moved by
    ``from_global`` (global -> the figure's frame). Empty without the file."""
    path = root / "maps" / f"{location}.drivable.wkb"
    if not path.is_file():
        return [], []
    from shapely import wkb
    from shapely.geometry import Point

    area = wkb.loads(path.read_bytes()).intersection(
        Point(float(origin[0]), float(origin[1])).buffer(VIEW_RADIUS)
    )
    polygons = list(getattr(area, "geoms", [area]))
    exterior, interior = [], []
    for polygon in polygons:
        if polygon.is_empty or polygon.geom_type != "Polygon":
            continue
        exterior.append(from_global(np.asarray(polygon.exterior.coords, np.float64)[:, :2]))
        interior += [
            from_global(np.asarray(r.coords, np.float64)[:, :2]) for r in polygon.interiors
        ]
    return exterior, interior
