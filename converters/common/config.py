"""The conversion settings every converter shares, and the range check on coordinates.

:class:`ConvertConfig` is stored in the manifest and in every shard's metadata, so a
dataset documents how it was made; :func:`check_coordinates` is the one rule a global
coordinate must pass (finite, within :data:`COORDINATE_LIMIT`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from trajbench import schema
from trajbench.core.errors import ConfigError, DataError

FRAMES = ("agent", "translate")
# Every global coordinate a converter reads (positions, lane and map points) must satisfy
# |x|, |y| <= COORDINATE_LIMIT metres: far beyond any map (nuScenes' largest canvas is
# about 3 km, Waymo / ScenarioNet scenes are centred within tens of km), yet small enough
# that float32 local coordinates keep centimetres. A value beyond it is a corrupt record.
COORDINATE_LIMIT = 1e5
# bounds on the sizes a conversion allocates from its settings (docs/reliability.md)
MIN_LANE_RESOLUTION = 0.01  # metres; finer multiplies every lane's points
MAX_LANE_SEGMENT_POINTS = 1000  # each row holds max_lane_segments x this many points
MAX_ROW_ITEMS = 100_000  # max_neighbors, max_lane_segments


def check_coordinates(points: np.ndarray, where: str) -> None:
    """Raise a DataError naming ``where`` unless every value is finite and within
    :data:`COORDINATE_LIMIT` (points of any shape [..., 2])."""
    values = np.asarray(points, dtype=np.float64)
    if values.size == 0:
        return
    finite = np.isfinite(values)
    if not finite.all():
        raise DataError(f"{where}: non-finite coordinate")
    big = float(np.max(np.abs(values)))
    if big > COORDINATE_LIMIT:
        raise DataError(
            f"{where}: coordinate {big:.6g} m is outside the supported range "
            f"|x|, |y| <= {COORDINATE_LIMIT:.0f} m"
        )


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
        if not math.isfinite(self.lane_resolution) or self.lane_resolution < MIN_LANE_RESOLUTION:
            raise ConfigError(
                f"lane resolution must be a finite number > 0 m, at least {MIN_LANE_RESOLUTION} m "
                "(the limit), "
                f"got {self.lane_resolution}"
            )
        if not math.isfinite(self.neighbor_radius) or self.neighbor_radius < 0:
            raise ConfigError(
                f"neighbour radius must be a finite number >= 0 m, got {self.neighbor_radius}"
            )
        for name in ("crop_lateral", "crop_behind", "crop_ahead"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise ConfigError(
                    f"{name.replace('_', ' ')} must be a finite number >= 0 m, got {value}"
                )
        if not (
            0 <= self.max_neighbors <= MAX_ROW_ITEMS
            and 0 <= self.max_lane_segments <= MAX_ROW_ITEMS
        ):
            raise ConfigError(f"max neighbours and max lane segments must be in 0..{MAX_ROW_ITEMS}")
        if not 2 <= self.lane_segment_points <= MAX_LANE_SEGMENT_POINTS:
            raise ConfigError(
                f"lane segment points must be in 2..{MAX_LANE_SEGMENT_POINTS} (the limit), "
                f"got {self.lane_segment_points}"
            )
        unknown = set(self.neighbor_types) - set(schema.AGENT_TYPES)
        if unknown:
            raise ConfigError(
                f"unknown neighbour types {sorted(unknown)}; use {list(schema.AGENT_TYPES)}"
            )
        if self.workers < 1 or self.scenes_per_shard < 1:
            raise ConfigError("workers and scenes per shard must be >= 1")

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data.pop("workers")  # how fast it ran does not change what was written
        data["neighbor_types"] = list(self.neighbor_types)
        return data
