"""The schema rows of one AV2 scenario: one per target track, on the AV2 grid.

A target's history is steps 0..49 (its observed states; the 50th is the current step
and the frame origin), its future steps 50..109 (masked where the track has no state,
and everywhere in a split without future, AV2's ``test``). Targets: the focal track;
with ``targets="scored"`` also every scored track that has a state at the current step.
Neighbours: every other track of a moving type (:data:`AGENT_TYPE_OF`) with an observed
current state, through :func:`trajbench.converters.common.build_sample` (radius, nearest first).

Beyond the core columns each row holds the optional ones (:mod:`trajbench.schema.optional`):
``target_heading`` [110] and ``target_velocity`` [110, 2] (the track's own heading and
velocity, turned into the sample frame: ``heading + rotation``, ``R(rotation) v``),
``target_category`` and ``neighbor_category`` (AV2's track category codes),
``neighbor_future`` [N, 60, 2] with its mask (the neighbours' futures, for multi-agent
scoring) and the lanes' ``lane_successor`` and ``lane_type``. AV2 gives no object sizes:
the rows have no ``target_size`` / ``neighbor_size`` (unknown for every AV2 sample).

Every float list column is stored as ``float64`` (:data:`FLOAT_TYPE`): computed in
double precision from av2's own float64 values, the positions, lane points, headings
and velocities stay within 1e-6 m (m/s, rad) of av2's loader anywhere in a scenario,
where float32 would lose up to 4e-6 m at 64 m from the agent.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trajbench import schema
from trajbench.converters.av2.scenario import CURRENT_STEP, OBSERVED_STEPS, Av2Scenario
from trajbench.converters.common import ConvertConfig, LaneMap, NeighborBatch, build_sample
from trajbench.core.geometry import wrap_angle

SOURCE = "av2"
TARGETS = ("focal", "scored")
FLOAT_TYPE = "float64"  # the shards' float type (trajbench.schema.precision)

# AV2 object types -> the schema's agent types; static objects, background,
# construction and unknown objects are no agents (neither targets nor neighbours)
AGENT_TYPE_OF: dict[str, int] = {
    "vehicle": schema.AGENT_TYPES["vehicle"],
    "bus": schema.AGENT_TYPES["vehicle"],
    "pedestrian": schema.AGENT_TYPES["pedestrian"],
    "cyclist": schema.AGENT_TYPES["cyclist"],
    "motorcyclist": schema.AGENT_TYPES["cyclist"],
    "riderless_bicycle": schema.AGENT_TYPES["cyclist"],
}
_SCORED = schema.TRACK_CATEGORIES["SCORED_TRACK"]


def target_indices(scenario: Av2Scenario, targets: str) -> list[int]:
    """The focal track, then (``targets="scored"``) the scored tracks present at the
    current step, in track-id order."""
    chosen = [scenario.focal_index]
    if targets == "scored":
        for index in np.flatnonzero(scenario.categories == _SCORED).tolist():
            if index != scenario.focal_index and scenario.observed[index, CURRENT_STEP]:
                if scenario.object_types[index] in AGENT_TYPE_OF:
                    chosen.append(int(index))
    return chosen


def scenario_rows(
    scenario: Av2Scenario,
    lane_map: LaneMap,
    *,
    split: str,
    location: str,
    targets: str,
    has_future: bool,
    config: ConvertConfig,
    where: str,
) -> list[dict[str, Any]]:
    """One row per target (see the module docstring)."""
    agent = np.array([t in AGENT_TYPE_OF for t in scenario.object_types], dtype=bool)
    codes = np.array([AGENT_TYPE_OF.get(t, -1) for t in scenario.object_types], dtype=np.int64)
    history = scenario.position[:, :OBSERVED_STEPS]
    history_mask = scenario.observed[:, :OBSERVED_STEPS]
    future = scenario.position[:, OBSERVED_STEPS:]
    future_mask = scenario.present[:, OBSERVED_STEPS:] & has_future
    timestamp = int(round(float(scenario.timestamps_ns[CURRENT_STEP]) / 1000.0))
    rows = []
    for target in target_indices(scenario, targets):
        others = np.flatnonzero(agent & (np.arange(len(agent)) != target))
        neighbours = NeighborBatch(
            instance_token=[scenario.track_ids[i] for i in others.tolist()],
            agent_type=codes[others],
            history=history[others],
            history_mask=history_mask[others],
        )
        track_id = scenario.track_ids[target]
        row = build_sample(
            sample_id=f"{track_id}_{scenario.scenario_id}",
            split=split,
            source=SOURCE,
            scene_name=scenario.scenario_id,
            location=location,
            instance_token=track_id,
            sample_token=scenario.scenario_id,
            timestamp=timestamp,
            target_type=int(codes[target]) if codes[target] >= 0 else 0,
            target_yaw=float(scenario.heading[target, CURRENT_STEP]),
            target_history=history[target],
            target_history_mask=history_mask[target],
            target_future=future[target],
            target_future_mask=future_mask[target],
            neighbors=neighbours,
            lane_map=lane_map,
            config=config,
            where=where,
            lane_extras=True,
            float_type=FLOAT_TYPE,
        )
        _add_state(row, scenario, target, future_mask[target], history_mask[target])
        _add_neighbours(row, scenario, future, future_mask)
        rows.append(row)
    return rows


def _add_state(
    row: dict[str, Any],
    scenario: Av2Scenario,
    target: int,
    future_mask: np.ndarray,
    history_mask: np.ndarray,
) -> None:
    """The target's heading and velocity over all 110 steps, in the sample frame."""
    rotation = float(row["rotation"])
    mask = np.concatenate([history_mask, future_mask])
    heading = np.where(mask, wrap_angle(scenario.heading[target] + rotation), 0.0)
    velocity = schema.rotation_matrix(rotation) @ scenario.velocity[target].T
    row["target_heading"] = heading.astype(np.float64)
    row["target_velocity"] = np.where(mask[:, None], velocity.T, 0.0).astype(np.float64)
    row["target_category"] = int(scenario.categories[target])


def _add_neighbours(
    row: dict[str, Any], scenario: Av2Scenario, future: np.ndarray, future_mask: np.ndarray
) -> None:
    """Each kept neighbour's category and future (sample frame, 0 where masked)."""
    index_of = {track: i for i, track in enumerate(scenario.track_ids)}
    kept = np.array([index_of[t] for t in row["neighbor_id"]], dtype=np.int64)
    steps = future.shape[1]
    origin = np.array([row["origin_x"], row["origin_y"]], dtype=np.float64)
    if len(kept):
        mask = future_mask[kept]
        local = schema.to_local(future[kept], origin, float(row["rotation"]))
        row["neighbor_future"] = np.where(mask[..., None], local, 0.0).astype(np.float64)
        row["neighbor_future_mask"] = mask
    else:
        row["neighbor_future"] = np.zeros((0, steps, 2), np.float64)
        row["neighbor_future_mask"] = np.zeros((0, steps), bool)
    row["neighbor_category"] = scenario.categories[kept].astype(np.int8)
