"""What every converter shares: the config, the lane map index, sample assembly, shards.

A converter reads its source and, for each sample, hands :func:`build_sample` the
target's global track on the 2 Hz grid, its neighbours, and the location's
:class:`LaneMap`; :func:`run_conversion` then writes the shards (in parallel, resumable,
atomic) and the manifest. Nothing here knows which dataset the numbers came from.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import shapely
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from converters.geometry import nearest_segment_labels, split_polyline
from trajbench import schema
from trajbench.errors import ConfigError, DataError

FRAMES = ("agent", "translate")


@dataclass(frozen=True)
class ConvertConfig:
    """Settings of a conversion; stored in the manifest so a dataset documents itself.

    The lane crop is a box in the target's heading frame (heading along +y), as
    LAformer does: x in [-crop_lateral, crop_lateral], y in [-crop_behind, crop_ahead].
    """

    frame: str = "agent"  # "agent": rotate so the heading is +y (devkit); "translate": shift only
    lane_resolution: float = 1.0  # metres between discretised centreline points
    lane_segment_points: int = 10  # points per lane segment (9 m at 1 m resolution)
    neighbor_radius: float = 50.0  # metres around the target at the current keyframe
    neighbor_types: tuple[str, ...] = ("vehicle", "pedestrian", "cyclist")
    max_neighbors: int = 64
    crop_lateral: float = 50.0
    crop_behind: float = 20.0
    crop_ahead: float = 80.0
    max_lane_segments: int = 256
    scenes_per_shard: int = 16
    workers: int = 1

    def __post_init__(self) -> None:
        if self.frame not in FRAMES:
            raise ConfigError(f"frame must be one of {FRAMES}, got {self.frame!r}")
        if self.lane_resolution <= 0:
            raise ConfigError(f"lane resolution must be > 0, got {self.lane_resolution}")
        if self.lane_segment_points < 2:
            raise ConfigError(f"lane segment points must be >= 2, got {self.lane_segment_points}")
        unknown = set(self.neighbor_types) - set(schema.AGENT_TYPES)
        if unknown:
            raise ConfigError(f"unknown neighbour types {sorted(unknown)}; use {list(schema.AGENT_TYPES)}")
        if self.workers < 1 or self.scenes_per_shard < 1:
            raise ConfigError("workers and scenes per shard must be >= 1")

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data.pop("workers")  # how fast it ran does not change what was written
        data["neighbor_types"] = list(self.neighbor_types)
        return data


@dataclass
class LaneInput:
    """One lane or lane connector as a converter hands it over (global metres)."""

    token: str
    points: np.ndarray  # [n, 2] discretised centreline in driving direction
    is_connector: bool = False
    predecessors: Sequence[str] = ()  # tokens of lanes that feed into this one


@dataclass
class LaneMap:
    """All lane segments of one location with a spatial index, built once per location.

    Segment arrays are padded to P points: ``points`` [S, P, 2], ``point_mask`` [S, P].
    ``predecessor`` [S] is the segment that leads into each one: the previous segment of
    the same lane, or the last segment of a predecessor lane (-1 when there is none).
    """

    points: np.ndarray
    point_mask: np.ndarray
    token: list[str]
    is_connector: np.ndarray
    predecessor: np.ndarray
    tree: shapely.STRtree = field(repr=False)

    @classmethod
    def build(cls, lanes: Iterable[LaneInput], segment_points: int) -> LaneMap:
        seg_points: list[np.ndarray] = []
        seg_token: list[str] = []
        seg_connector: list[bool] = []
        seg_pred: list[int] = []
        lane_first: dict[str, int] = {}
        lane_last: dict[str, int] = {}
        lane_inputs = list(lanes)
        for lane in lane_inputs:
            pts = np.asarray(lane.points, dtype=np.float64)
            if len(pts) == 0:
                continue
            pieces = split_polyline(pts, segment_points)
            first = len(seg_points)
            for i, piece in enumerate(pieces):
                seg_points.append(piece)
                seg_token.append(lane.token)
                seg_connector.append(bool(lane.is_connector))
                seg_pred.append(first + i - 1 if i > 0 else -1)
            lane_first[lane.token] = first
            lane_last[lane.token] = len(seg_points) - 1
        # first segment of each lane: chain to the last segment of a predecessor lane
        for lane in lane_inputs:
            if lane.token not in lane_first:
                continue
            for pred in lane.predecessors:
                if pred in lane_last:
                    seg_pred[lane_first[lane.token]] = lane_last[pred]
                    break
        count = len(seg_points)
        points = np.zeros((count, segment_points, 2), dtype=np.float64)
        mask = np.zeros((count, segment_points), dtype=bool)
        for i, piece in enumerate(seg_points):
            points[i, : len(piece)] = piece
            mask[i, : len(piece)] = True
        geoms = [
            shapely.LineString(p) if len(p) >= 2 else shapely.Point(p[0]) for p in seg_points
        ]
        return cls(
            points=points,
            point_mask=mask,
            token=seg_token,
            is_connector=np.asarray(seg_connector, dtype=bool),
            predecessor=np.asarray(seg_pred, dtype=np.int64),
            tree=shapely.STRtree(geoms),
        )

    def __len__(self) -> int:
        return len(self.token)

    def query_box(self, origin: np.ndarray, yaw: float, config: ConvertConfig) -> np.ndarray:
        """Indices of segments that intersect the crop box around ``origin`` (heading ``yaw``)."""
        if len(self) == 0:
            return np.zeros(0, dtype=np.int64)
        theta = np.pi / 2 - yaw  # into the heading frame
        corners_local = np.array(
            [
                [-config.crop_lateral, -config.crop_behind],
                [config.crop_lateral, -config.crop_behind],
                [config.crop_lateral, config.crop_ahead],
                [-config.crop_lateral, config.crop_ahead],
            ]
        )
        corners = schema.to_global(corners_local, origin, theta)
        box = shapely.Polygon(corners)
        return np.asarray(self.tree.query(box, predicate="intersects"), dtype=np.int64)


@dataclass
class NeighborTrack:
    """A surrounding agent on the target's 2 Hz history grid (global metres)."""

    instance_token: str
    agent_type: int
    history: np.ndarray  # [H, 2]
    history_mask: np.ndarray  # [H]


def build_sample(
    *,
    sample_id: str,
    split: str,
    source: str,
    scene_name: str,
    location: str,
    instance_token: str,
    sample_token: str,
    timestamp: int,
    target_type: int,
    target_yaw: float,
    target_history: np.ndarray,
    target_history_mask: np.ndarray,
    target_future: np.ndarray,
    target_future_mask: np.ndarray,
    neighbors: Sequence[NeighborTrack],
    lane_map: LaneMap,
    config: ConvertConfig,
    where: str,
) -> dict[str, Any]:
    """Assemble one schema row: normalise to the target frame, crop lanes, label steps.

    ``target_history`` [H, 2] is oldest first with the current position last (it must be
    valid); all inputs are global. Neighbours are kept when their current position lies
    within ``neighbor_radius``, nearest first; lane segments in the crop box, nearest first.
    """
    history_mask = np.asarray(target_history_mask, bool)
    if not history_mask[-1]:
        raise DataError(f"{where}: sample {sample_id}: target has no current position")
    for name, values in (("history", target_history), ("future", target_future)):
        if not np.all(np.isfinite(np.asarray(values, np.float64))):
            raise DataError(f"{where}: sample {sample_id}: non-finite target {name} coordinate")
    if not np.isfinite(target_yaw):
        raise DataError(f"{where}: sample {sample_id}: non-finite target heading")
    origin = np.asarray(target_history[-1], dtype=np.float64)
    rotation = float(np.pi / 2 - target_yaw) if config.frame == "agent" else 0.0

    def local(points: np.ndarray, mask: np.ndarray) -> np.ndarray:
        out = schema.to_local(points, origin, rotation)
        return np.where(np.asarray(mask, bool)[..., None], out, 0.0)

    # neighbours
    kept: list[tuple[float, NeighborTrack]] = []
    for nb in neighbors:
        if schema.AGENT_TYPE_NAMES.get(nb.agent_type) not in config.neighbor_types:
            continue
        if not nb.history_mask[-1]:
            continue
        if not np.all(np.isfinite(nb.history[np.asarray(nb.history_mask, bool)])):
            raise DataError(
                f"{where}: sample {sample_id}: non-finite coordinate of agent {nb.instance_token}"
            )
        distance = float(np.linalg.norm(nb.history[-1] - origin))
        if distance <= config.neighbor_radius:
            kept.append((distance, nb))
    kept.sort(key=lambda item: item[0])
    kept = kept[: config.max_neighbors]
    h = schema.HISTORY_STEPS
    n_hist = np.zeros((len(kept), h, 2), np.float32)
    n_mask = np.zeros((len(kept), h), bool)
    for i, (_, nb) in enumerate(kept):
        n_mask[i] = nb.history_mask
        n_hist[i] = local(nb.history, nb.history_mask)

    # lanes
    candidates = lane_map.query_box(origin, target_yaw, config)
    if len(candidates):
        seg_local = schema.to_local(lane_map.points[candidates], origin, rotation)
        seg_mask = lane_map.point_mask[candidates]
        dist = np.where(seg_mask, np.linalg.norm(seg_local, axis=-1), np.inf).min(axis=1)
        order = np.lexsort((candidates, dist))[: config.max_lane_segments]
        candidates, seg_local, seg_mask = candidates[order], seg_local[order], seg_mask[order]
        seg_local = np.where(seg_mask[..., None], seg_local, 0.0)
    else:
        seg_local = np.zeros((0, config.lane_segment_points, 2))
        seg_mask = np.zeros((0, config.lane_segment_points), bool)
    position = {int(g): i for i, g in enumerate(candidates)}
    global_pred = lane_map.predecessor[candidates] if len(candidates) else np.zeros(0, np.int64)
    lane_predecessor = np.array([position.get(int(p), -1) for p in global_pred], np.int32)

    future_mask = np.asarray(target_future_mask, bool)
    future_local = local(target_future, future_mask)
    labels = nearest_segment_labels(future_local, future_mask, seg_local, seg_mask)

    return {
        "sample_id": sample_id,
        "split": split,
        "source": source,
        "scene_name": scene_name,
        "location": location,
        "instance_token": instance_token,
        "sample_token": sample_token,
        "frame": config.frame,
        "timestamp": int(timestamp),
        "origin_x": float(origin[0]),
        "origin_y": float(origin[1]),
        "origin_yaw": float(target_yaw),
        "rotation": rotation,
        "target_history": local(target_history, history_mask).astype(np.float32),
        "target_history_mask": history_mask,
        "target_future": future_local.astype(np.float32),
        "target_future_mask": future_mask,
        "target_type": int(target_type),
        "neighbor_count": len(kept),
        "neighbor_id": [nb.instance_token for _, nb in kept],
        "neighbor_type": np.array([nb.agent_type for _, nb in kept], np.int8),
        "neighbor_history": n_hist,
        "neighbor_history_mask": n_mask,
        "lane_count": len(candidates),
        "lane_points": seg_local.astype(np.float32),
        "lane_point_mask": seg_mask,
        "lane_token": [lane_map.token[int(g)] for g in candidates],
        "lane_is_connector": lane_map.is_connector[candidates] if len(candidates) else np.zeros(0, bool),
        "lane_has_predecessor": global_pred >= 0,
        "lane_predecessor": lane_predecessor,
        "lane_label": labels,
    }


# --------------------------------------------------------------------------- shards


@dataclass(frozen=True)
class ShardJob:
    """One shard to write: a group of scenes of one split."""

    split: str
    index: int
    scenes: tuple[str, ...]

    def path(self, out: Path) -> Path:
        return out / self.split / f"shard-{self.index:05d}.parquet"


def plan_shards(scenes_by_split: Mapping[str, Sequence[str]], scenes_per_shard: int) -> list[ShardJob]:
    """Deterministic shard plan: scenes sorted by name, cut into fixed-size groups."""
    jobs = []
    for split, scenes in scenes_by_split.items():
        ordered = sorted(scenes)
        for i in range(0, len(ordered), scenes_per_shard):
            jobs.append(ShardJob(split, i // scenes_per_shard, tuple(ordered[i : i + scenes_per_shard])))
    return jobs


# The extractor runs in worker processes; it is set before the pool forks so large
# read-only state (tables, lane maps) is shared copy-on-write instead of pickled.
_EXTRACTOR: Callable[[ShardJob], list[dict[str, Any]]] | None = None
_SHARD_CONTEXT: dict[str, Any] = {}


def _write_job(job: ShardJob) -> tuple[ShardJob, int]:
    assert _EXTRACTOR is not None
    out: Path = _SHARD_CONTEXT["out"]
    rows = _EXTRACTOR(job)
    count = schema.write_shard(
        rows,
        job.path(out),
        lane_segment_points=_SHARD_CONTEXT["lane_segment_points"],
        where=f"{_SHARD_CONTEXT['source_label']} ({job.split}, scenes {job.scenes[0]}..{job.scenes[-1]})",
        extra_metadata={"trajbench.source": _SHARD_CONTEXT["source"]},
    )
    return job, count


def run_conversion(
    *,
    out: Path,
    source: str,
    source_label: str,
    jobs: Sequence[ShardJob],
    extract: Callable[[ShardJob], list[dict[str, Any]]],
    config: ConvertConfig,
    fingerprint: str,
    extra_manifest: Mapping[str, Any] | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Write every planned shard (skipping finished ones) and then the manifest.

    Resumable: a shard that exists under its final name is complete (it was renamed
    into place only after it was fully written) and is skipped. The settings of a
    conversion are pinned in ``OUT/.trajbench-convert.json`` so a rerun with other
    settings cannot mix two datasets. Returns the manifest.
    """
    global _EXTRACTOR
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    settings = {"source": source, "fingerprint": fingerprint, "config": config.to_json(),
                "schema_version": schema.SCHEMA_VERSION}
    pin = out / ".trajbench-convert.json"
    if pin.exists():
        previous = json.loads(pin.read_text())
        if previous != settings:
            raise ConfigError(
                f"{out} already holds a conversion with other settings or another source "
                f"(see {pin}); use a new --out folder or delete this one"
            )
    else:
        schema.atomic_write_json(pin, settings)

    todo = [job for job in jobs if not job.path(out).exists()]
    _EXTRACTOR = extract
    _SHARD_CONTEXT.update(
        out=out, lane_segment_points=config.lane_segment_points, source=source,
        source_label=source_label,
    )
    columns = [TextColumn("[bold]convert"), BarColumn(), MofNCompleteColumn(),
               TextColumn("shards"), TimeRemainingColumn()]
    with Progress(*columns, disable=not progress, transient=False) as bar:
        task = bar.add_task("convert", total=len(jobs), completed=len(jobs) - len(todo))
        if config.workers > 1 and len(todo) > 1:
            context = multiprocessing.get_context("fork")
            with context.Pool(min(config.workers, len(todo))) as pool:
                for _ in pool.imap_unordered(_write_job, todo):
                    bar.advance(task)
        else:
            for job in todo:
                _write_job(job)
                bar.advance(task)

    counts: dict[str, int] = {}
    shards: dict[str, int] = {}
    for job in jobs:
        rows = pq.ParquetFile(job.path(out)).metadata.num_rows
        counts[job.split] = counts.get(job.split, 0) + rows
        shards[job.split] = shards.get(job.split, 0) + 1
    manifest_path = out / "manifest.json"
    manifest: dict[str, Any] = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    splits = dict(manifest.get("splits", {}))
    for split in counts:
        splits[split] = {"samples": counts[split], "shards": shards[split]}
    empty = [split for split, n in counts.items() if n == 0]
    if empty:
        for job in jobs:
            if job.split in empty:
                job.path(out).unlink(missing_ok=True)
        raise DataError(f"{source_label}: the conversion produced no samples for split(s) {empty}")
    manifest.update(
        {
            "schema_version": schema.SCHEMA_VERSION,
            "source": source,
            "source_label": source_label,
            "fingerprint": fingerprint,
            "config": config.to_json(),
            "splits": dict(sorted(splits.items())),
            "history_steps": schema.HISTORY_STEPS,
            "future_steps": schema.FUTURE_STEPS,
            "sample_rate_hz": schema.SAMPLE_RATE_HZ,
            "lane_segment_points": config.lane_segment_points,
        }
    )
    manifest.update(extra_manifest or {})
    schema.atomic_write_json(manifest_path, manifest)
    return manifest


def write_drivable_area(out: Path, location: str, geometry: shapely.Geometry) -> Path:
    """Store a location's drivable area (global coordinates) for the off-road metric."""
    path = Path(out) / "maps" / f"{location}.drivable.wkb"
    schema.atomic_write_bytes(path, shapely.to_wkb(geometry))
    return path


def fingerprint_files(paths: Iterable[Path], root: Path) -> str:
    """sha256 over (relative path, size, content) of the source files, in sorted order."""
    digest = hashlib.sha256()
    for path in sorted(Path(p) for p in paths):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(str(os.path.getsize(path)).encode())
        with open(path, "rb") as handle:
            for chunk in iter(lambda: handle.read(1 << 20), b""):
                digest.update(chunk)
    return digest.hexdigest()
