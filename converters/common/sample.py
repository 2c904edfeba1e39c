"""One schema row from a target's global track, its neighbours and the lane map.

:func:`build_sample` normalises everything to the target frame, keeps the nearest
neighbours within the radius, crops and orders the lane segments and labels each
future step with its nearest segment.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from converters.common.config import ConvertConfig
from converters.common.lanes import LaneMap
from converters.geometry import nearest_segment_labels
from trajbench import schema
from trajbench.errors import DataError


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
        "lane_is_connector": lane_map.is_connector[candidates]
        if len(candidates)
        else np.zeros(0, bool),
        "lane_has_predecessor": global_pred >= 0,
        "lane_predecessor": lane_predecessor,
        "lane_label": labels,
    }
