"""One schema row from a target's global track, its neighbours and the lane map.

:func:`build_sample` normalises everything to the target frame, keeps the nearest
neighbours within the radius, crops and orders the lane segments and labels each
future step with its nearest segment. Neighbours come as a list of
:class:`NeighborTrack` or, without a Python object per agent, as one
:class:`NeighborBatch` of arrays; both give the same row.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from trajbench import schema
from trajbench.converters.common.config import ConvertConfig
from trajbench.converters.common.lanes import LaneMap
from trajbench.converters.geometry import nearest_segment_labels
from trajbench.core.errors import DataError


@dataclass
class NeighborTrack:
    """A surrounding agent on the target's 2 Hz history grid (global metres)."""

    instance_token: str
    agent_type: int
    history: np.ndarray  # [H, 2]
    history_mask: np.ndarray  # [H]


@dataclass
class NeighborBatch:
    """N surrounding agents as arrays (global metres): one :class:`NeighborTrack` per row.

    ``instance_token`` [N] (list), ``agent_type`` [N] integer codes, ``history`` [N, H, 2]
    and ``history_mask`` [N, H] on the target's history grid.
    """

    instance_token: Sequence[str]
    agent_type: np.ndarray
    history: np.ndarray
    history_mask: np.ndarray

    @classmethod
    def from_tracks(
        cls, tracks: Sequence[NeighborTrack], history_steps: int | None = None
    ) -> NeighborBatch:
        """Stack a list of tracks (an empty list gives N = 0 with H = ``history_steps``,
        0 when not given)."""
        if not tracks:
            h = history_steps or 0
            return cls([], np.zeros(0, np.int64), np.zeros((0, h, 2)), np.zeros((0, h), bool))
        return cls(
            [nb.instance_token for nb in tracks],
            np.array([nb.agent_type for nb in tracks], dtype=np.int64),
            np.stack([np.asarray(nb.history, dtype=np.float64) for nb in tracks]),
            np.stack([np.asarray(nb.history_mask, dtype=bool) for nb in tracks]),
        )


@functools.lru_cache(maxsize=16)
def _neighbour_codes(names: tuple[str, ...]) -> np.ndarray:
    """The agent type codes of the type ``names`` (``config.neighbor_types``), as [1, T]."""
    codes = sorted(code for code, name in schema.AGENT_TYPE_NAMES.items() if name in names)
    return np.array(codes, dtype=np.int64)[None, :]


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
    neighbors: Sequence[NeighborTrack] | NeighborBatch,
    lane_map: LaneMap,
    config: ConvertConfig,
    where: str,
    lane_extras: bool = False,
    float_type: str = schema.DEFAULT_FLOAT_TYPE,
) -> dict[str, Any]:
    """Assemble one schema row: normalise to the target frame, crop lanes, label steps.

    ``target_history`` [H, 2] is oldest first with the current position last (it must be
    valid); all inputs are global. A neighbour is a candidate when its type is one of
    ``config.neighbor_types`` and its current position (the last history step) is valid;
    a candidate with a non-finite valid coordinate is an error. Candidates with
    ``d = ||p_now - origin|| <= neighbor_radius`` are kept, nearest first (ties in input
    order), at most ``max_neighbors``; lane segments in the crop box, nearest first.
    ``lane_extras`` adds the optional ``lane_successor`` (index in the sample, -1 none)
    and ``lane_type`` columns. The coordinates are computed in float64 and stored as
    ``float_type`` (the shard's, :mod:`trajbench.schema.precision`).
    """
    dtype = np.float64 if float_type == "float64" else np.float32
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

    # neighbours: one NumPy pass over all of them
    batch = (
        neighbors
        if isinstance(neighbors, NeighborBatch)
        else NeighborBatch.from_tracks(neighbors, len(history_mask))
    )
    nb_types = np.asarray(batch.agent_type)
    nb_history = np.asarray(batch.history, dtype=np.float64)
    nb_mask = np.asarray(batch.history_mask, dtype=bool)
    candidate = (nb_types[:, None] == _neighbour_codes(config.neighbor_types)).any(axis=1)
    if len(nb_types):
        candidate &= nb_mask[:, -1]
    bad = candidate & ~(np.isfinite(nb_history).all(axis=-1) | ~nb_mask).all(axis=-1)
    if bad.any():
        token = batch.instance_token[int(np.flatnonzero(bad)[0])]
        raise DataError(f"{where}: sample {sample_id}: non-finite coordinate of agent {token}")
    chosen = np.flatnonzero(candidate)
    offset = nb_history[chosen, -1] - origin  # [C, 2]
    # ||d|| as np.linalg.norm computes it for one vector: sqrt(d . d), the dot product
    # of each row with itself (a batched matmul of [1, 2] @ [2, 1] takes the same path)
    distance = np.sqrt((offset[:, None, :] @ offset[:, :, None])[:, 0, 0])
    near = distance <= config.neighbor_radius
    chosen, distance = chosen[near], distance[near]
    kept = chosen[np.argsort(distance, kind="stable")][: config.max_neighbors]
    h = len(history_mask)
    n_hist = np.zeros((len(kept), h, 2), dtype)
    n_mask = np.zeros((len(kept), h), bool)
    if len(kept):
        n_mask[:] = nb_mask[kept]
        n_hist[:] = local(nb_history[kept], n_mask)
    tokens = batch.instance_token
    neighbor_id = [tokens[i] for i in kept.tolist()]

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
    global_pred = lane_map.predecessor[candidates] if len(candidates) else np.zeros(0, np.int64)
    lane_predecessor = _positions(candidates, global_pred)

    future_mask = np.asarray(target_future_mask, bool)
    future_local = local(target_future, future_mask)
    labels = _lane_labels(
        future_local, target_future, future_mask, seg_local, seg_mask, lane_map, candidates
    )
    lane_tokens = lane_map.token
    row = {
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
        "target_history": local(target_history, history_mask).astype(dtype),
        "target_history_mask": history_mask,
        "target_future": future_local.astype(dtype),
        "target_future_mask": future_mask,
        "target_type": int(target_type),
        "neighbor_count": len(kept),
        "neighbor_id": neighbor_id,
        "neighbor_type": nb_types[kept].astype(np.int8),
        "neighbor_history": n_hist,
        "neighbor_history_mask": n_mask,
        "lane_count": len(candidates),
        "lane_points": seg_local.astype(dtype),
        "lane_point_mask": seg_mask,
        "lane_token": [lane_tokens[g] for g in candidates.tolist()],
        "lane_is_connector": lane_map.is_connector[candidates]
        if len(candidates)
        else np.zeros(0, bool),
        "lane_has_predecessor": global_pred >= 0,
        "lane_predecessor": lane_predecessor,
        "lane_label": labels,
    }
    if lane_extras:
        succ = lane_map.successor[candidates] if len(candidates) else np.zeros(0, np.int64)
        row["lane_successor"] = _positions(candidates, succ)
        row["lane_type"] = (
            lane_map.lane_type[candidates] if len(candidates) else np.zeros(0, np.int8)
        )
    return row


def _positions(candidates: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    """Where each of ``wanted`` sits in ``candidates`` (distinct indices), -1 if absent (int32)."""
    if len(candidates) == 0:
        return np.zeros(0, np.int32)
    sorter = np.argsort(candidates, kind="stable")
    at = np.minimum(np.searchsorted(candidates, wanted, sorter=sorter), len(candidates) - 1)
    found = candidates[sorter[at]] == wanted
    return np.where(found, sorter[at], -1).astype(np.int32)


# margin on the pruning bound of :func:`_lane_labels`: far above the rounding of a
# distance of a few km (~1e-12 m), far below any real gap between lanes
_PRUNE_MARGIN_M = 1e-6


def _lane_labels(
    future_local: np.ndarray,
    future_global: np.ndarray,
    future_mask: np.ndarray,
    seg_local: np.ndarray,
    seg_mask: np.ndarray,
    lane_map: LaneMap,
    candidates: np.ndarray,
) -> np.ndarray:
    """:func:`~trajbench.converters.geometry.nearest_segment_labels` of the local frame, scoring fewer segments.

    Segment l (``lane_map`` index ``candidates[l]``) can be the nearest to step t only
    if its bounding-box distance ``lb(t, l) = ||max(low_l - y_t, 0, y_t - high_l)||``
    (global box; a lower bound of the distance to its polyline, which the change of
    frame does not alter) is at most ``ub(t) = min_l ||y_t - p_l0||`` (the distance to
    the nearest first point, an upper bound of the minimum) plus
    :data:`_PRUNE_MARGIN_M`. Only segments that pass for some valid step are scored,
    in their order, so the argmin (first index on a tie) and the labels are exactly
    those of scoring all ``seg_local``.
    """
    valid = np.asarray(future_mask, bool)
    if len(candidates) == 0 or not valid.any():
        return nearest_segment_labels(future_local, valid, seg_local[:0], seg_mask[:0])
    q = np.asarray(future_global, dtype=np.float64)[valid]
    qx, qy = q[:, 0, None], q[:, 1, None]  # [V, 1]; x and y apart, so every array is [V, L]
    low, high, start = (
        lane_map.box_low[candidates],
        lane_map.box_high[candidates],
        lane_map.points[candidates, 0],
    )
    gx = np.maximum(np.maximum(low[:, 0] - qx, qx - high[:, 0]), 0.0)
    gy = np.maximum(np.maximum(low[:, 1] - qy, qy - high[:, 1]), 0.0)
    lower = np.sqrt(gx * gx + gy * gy)  # [V, L]
    fx, fy = start[:, 0] - qx, start[:, 1] - qy
    upper = np.sqrt(fx * fx + fy * fy).min(axis=1)  # [V]
    keep = np.flatnonzero((lower <= (upper + _PRUNE_MARGIN_M)[:, None]).any(axis=0))
    labels = nearest_segment_labels(future_local, valid, seg_local[keep], seg_mask[keep])
    return np.where(labels >= 0, keep[np.maximum(labels, 0)], -1).astype(np.int32)
