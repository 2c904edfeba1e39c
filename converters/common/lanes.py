"""Lane inputs and the per-location lane map: segments of P points with a spatial index.

A converter hands over each lane or connector as a :class:`LaneInput` (global metres);
:meth:`LaneMap.build` cuts them into fixed-size segments, chains predecessors and
builds one STRtree, so :meth:`LaneMap.query_box` finds the segments in a crop box.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely

from trajbench import schema
from trajbench.converters.common.config import ConvertConfig
from trajbench.converters.geometry import split_polyline


@dataclass
class LaneInput:
    """One lane or lane connector as a converter hands it over (global metres)."""

    token: str
    points: np.ndarray  # [n, 2] discretised centreline in driving direction
    is_connector: bool = False
    predecessors: Sequence[str] = ()  # tokens of lanes that feed into this one
    successors: Sequence[str] = ()  # tokens of lanes this one feeds into
    lane_type: int = -1  # a ``schema.LANE_TYPES`` code, -1 when the source has none


@dataclass
class LaneMap:
    """All lane segments of one location with a spatial index, built once per location.

    Segment arrays are padded to P points: ``points`` [S, P, 2], ``point_mask`` [S, P].
    ``predecessor`` [S] is the segment that leads into each one: the previous segment of
    the same lane, or the last segment of a predecessor lane (-1 when there is none).
    ``box_low`` / ``box_high`` [S, 2] are each segment's bounding box (min / max of its
    valid points), derived from ``points`` and ``point_mask``. ``successor`` [S] is the
    segment each one leads into (the next segment of the same lane, or the first segment
    of a successor lane; -1 none) and ``lane_type`` [S] its lane's type code.
    """

    points: np.ndarray
    point_mask: np.ndarray
    token: list[str]
    is_connector: np.ndarray
    predecessor: np.ndarray
    tree: shapely.STRtree = field(repr=False)
    successor: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    lane_type: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    box_low: np.ndarray = field(init=False, repr=False)
    box_high: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        inside = self.point_mask[..., None]
        self.box_low = np.where(inside, self.points, np.inf).min(axis=1, initial=np.inf)
        self.box_high = np.where(inside, self.points, -np.inf).max(axis=1, initial=-np.inf)

    @classmethod
    def build(cls, lanes: Iterable[LaneInput], segment_points: int) -> LaneMap:
        seg_points: list[np.ndarray] = []
        seg_token: list[str] = []
        seg_connector: list[bool] = []
        seg_pred: list[int] = []
        seg_succ: list[int] = []
        seg_type: list[int] = []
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
                seg_succ.append(first + i + 1 if i < len(pieces) - 1 else -1)
                seg_type.append(int(lane.lane_type))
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
            for succ in lane.successors:
                if succ in lane_first:
                    seg_succ[lane_last[lane.token]] = lane_first[succ]
                    break
        count = len(seg_points)
        # all segments at once (one NumPy fill, one shapely call per geometry type): a
        # segment of n >= 2 points is a LineString of them, a single point a Point
        lengths = np.array([len(piece) for piece in seg_points], dtype=np.int64)
        points = np.zeros((count, segment_points, 2), dtype=np.float64)
        mask = np.arange(segment_points)[None, :] < lengths[:, None]
        if count:
            points[mask] = np.concatenate(seg_points)  # row-major: segment by segment
        geoms = np.empty(count, dtype=object)
        lines = lengths >= 2
        if lines.any():
            geoms[lines] = shapely.linestrings(
                points[mask & lines[:, None]],
                indices=np.repeat(np.arange(int(lines.sum())), lengths[lines]),
            )
        if not lines.all():
            geoms[~lines] = shapely.points(points[~lines, 0])
        return cls(
            points=points,
            point_mask=mask,
            token=seg_token,
            is_connector=np.asarray(seg_connector, dtype=bool),
            predecessor=np.asarray(seg_pred, dtype=np.int64),
            tree=shapely.STRtree(geoms),
            successor=np.asarray(seg_succ, dtype=np.int64),
            lane_type=np.asarray(seg_type, dtype=np.int8),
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
        box = shapely.polygons(corners)  # the ring closes itself, as shapely.Polygon's does
        return np.asarray(self.tree.query(box, predicate="intersects"), dtype=np.int64)
