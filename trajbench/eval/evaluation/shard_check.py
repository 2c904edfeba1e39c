"""Whether a shard folder matches the one a run was trained on: frame, lane segment
points, history / future steps, step and schema version (:func:`check_shards_match`)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from trajbench import schema
from trajbench.core.errors import DataError
from trajbench.data import ShardDataset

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
