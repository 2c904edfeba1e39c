"""Which agents at which keyframes become samples, and their schema rows (package docstring)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from trajbench import schema
from trajbench.converters.common import ConvertConfig, LaneMap, NeighborTrack, build_sample
from trajbench.converters.scenarionet.grids import NUSCENES_SAMPLING, SampleGrid
from trajbench.converters.scenarionet.lanes import build_lane_inputs, lane_records
from trajbench.converters.scenarionet.scenario import SOURCE, STEPS_PER_KEYFRAME, Scenario, Track
from trajbench.core.errors import ConfigError
from trajbench.core.geometry import polyline_length

PAST_KEYFRAMES = schema.HISTORY_STEPS - 1
FUTURE_KEYFRAMES = schema.FUTURE_STEPS
DEFAULT_MIN_DISPLACEMENT = 2.0  # metres of path over history + future; below = parked


@dataclass(frozen=True)
class SelectionRules:
    """Which agents at which keyframes become samples (see the module docstring)."""

    min_displacement: float = DEFAULT_MIN_DISPLACEMENT
    include_sdc: bool = False

    def __post_init__(self) -> None:
        if not math.isfinite(self.min_displacement) or self.min_displacement < 0:
            raise ConfigError(
                f"min displacement must be a finite number >= 0 m, got {self.min_displacement}"
            )

    def to_json(self) -> dict[str, Any]:
        return {
            "target_types": ["VEHICLE", "TYPE_VEHICLE"],
            "keyframe_every_steps": STEPS_PER_KEYFRAME,
            "past_keyframes": PAST_KEYFRAMES,
            "future_keyframes_required": FUTURE_KEYFRAMES,
            "min_displacement_m": self.min_displacement,
            "displacement": "path length over the valid history and future keyframes",
            "include_sdc": self.include_sdc,
        }


def history_steps(step: int) -> np.ndarray:
    """10 Hz steps of the nuScenes-grid history of keyframe ``step``, oldest first (may be < 0)."""
    return NUSCENES_SAMPLING.history_steps(step)


def future_steps(step: int) -> np.ndarray:
    """10 Hz steps of the nuScenes-grid future of keyframe ``step``."""
    return NUSCENES_SAMPLING.future_steps(step)


def _on_grid(track: Track, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    inside = (steps >= 0) & (steps < len(track.valid))
    clipped = np.clip(steps, 0, len(track.valid) - 1)
    mask = inside & track.valid[clipped]
    points = np.where(mask[:, None], track.position[clipped], 0.0)
    return points, mask


def select_targets(
    scenario: Scenario, rules: SelectionRules, sampling: SampleGrid = NUSCENES_SAMPLING
) -> list[tuple[int, Track]]:
    """(current step, track) of every sample on ``sampling``'s grid, ordered by step then
    object id: valid at every future point of the grid, moved ``min_displacement``."""
    picked = []
    for step in sampling.current_steps(scenario):
        future = sampling.future_steps(step)
        if future[-1] >= scenario.length:
            break
        for object_id in sorted(scenario.tracks):
            track = scenario.tracks[object_id]
            if track.agent_type != "vehicle" or not track.valid[step]:
                continue
            if object_id == scenario.sdc_id and not rules.include_sdc:
                continue
            if not np.all(track.valid[future]):
                continue
            hist, hist_mask = _on_grid(track, sampling.history_steps(step))
            moved = polyline_length(np.concatenate([hist[hist_mask], track.position[future]]))
            if moved < rules.min_displacement:
                continue
            picked.append((step, track))
    return picked


def sample_token(scenario: Scenario, step: int) -> str:
    if scenario.sample_tokens is not None:
        return scenario.sample_tokens[step // STEPS_PER_KEYFRAME]
    return f"{scenario.scenario_id}-step{step:03d}"


def sample_timestamp(scenario: Scenario, step: int) -> int:
    if scenario.keyframe_timestamps is not None:
        return scenario.keyframe_timestamps[step // STEPS_PER_KEYFRAME]
    return int(scenario.timestamps_us[step])


def scenario_samples(
    scenario: Scenario,
    split: str,
    config: ConvertConfig,
    rules: SelectionRules,
    where: str,
    sampling: SampleGrid = NUSCENES_SAMPLING,
) -> list[dict[str, Any]]:
    """Every sample of one scenario on ``sampling``'s grid as schema rows (through
    :func:`build_sample`)."""
    targets = select_targets(scenario, rules, sampling)
    if not targets:
        return []
    lanes = lane_records(scenario.map_features, config.lane_resolution, where)
    inputs, _ = build_lane_inputs(lanes)
    lane_map = LaneMap.build(inputs, config.lane_segment_points)
    codes = schema.AGENT_TYPES
    neighbours_at: dict[int, list[NeighborTrack]] = {}
    rows = []
    for step, track in targets:
        if step not in neighbours_at:
            grid = sampling.history_steps(step)
            found = []
            for object_id in sorted(scenario.tracks):
                other = scenario.tracks[object_id]
                if other.agent_type is None or not other.valid[step]:
                    continue
                if object_id == scenario.sdc_id and not rules.include_sdc:
                    continue
                points, mask = _on_grid(other, grid)
                found.append(NeighborTrack(object_id, codes[other.agent_type], points, mask))
            neighbours_at[step] = found
        history, history_mask = _on_grid(track, sampling.history_steps(step))
        future, future_mask = _on_grid(track, sampling.future_steps(step))
        token = sample_token(scenario, step)
        rows.append(
            build_sample(
                sample_id=f"{track.object_id}_{token}",
                split=split,
                source=SOURCE,
                scene_name=scenario.scene_name,
                location=scenario.location,
                instance_token=track.object_id,
                sample_token=token,
                timestamp=sample_timestamp(scenario, step),
                target_type=codes["vehicle"],
                target_yaw=float(track.heading[step]),
                target_history=history,
                target_history_mask=history_mask,
                target_future=future,
                target_future_mask=future_mask,
                neighbors=[
                    nb for nb in neighbours_at[step] if nb.instance_token != track.object_id
                ],
                lane_map=lane_map,
                config=config,
                where=where,
            )
        )
        _add_sizes(rows[-1], scenario, track, step)
    return rows


def _box(track: Track, step: int) -> np.ndarray:
    """The track's [2] length and width at ``step`` (0, 0: unknown)."""
    return track.size[step] if track.size is not None else np.zeros(2)


def _add_sizes(row: dict[str, Any], scenario: Scenario, track: Track, step: int) -> None:
    """``target_size`` and ``neighbor_size`` (length, width at the current step, m)."""
    row["target_size"] = _box(track, step).astype(np.float32)
    boxes = [_box(scenario.tracks[object_id], step) for object_id in row["neighbor_id"]]
    row["neighbor_size"] = np.array(boxes, np.float32).reshape(len(boxes), 2)
