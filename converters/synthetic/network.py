"""The road network of one location: roads, lanes, connectors and intersections.

Plain records (:class:`Road`, :class:`Lane`, :class:`Intersection`, :class:`SynthMap`)
that :mod:`~trajbench.converters.synthetic.road_map` builds, :mod:`~trajbench.converters.synthetic.map_json`
writes and :mod:`~trajbench.converters.synthetic.traffic` drives on; the cross-section widths
(shoulder, sidewalk, mouths, crossings); and :class:`_Tokens`, the seeded 32-hex token
source of maps and tables.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trajbench.converters.synthetic.paths import Piece, Pose, _rot

DENSE_STEP = 0.5  # m between centreline points used for motion
SHOULDER = 2.5  # m of parking shoulder outside the curbside lane (drivable)
SIDEWALK = 3.0  # m of walkway outside the shoulder
MOUTH_MARGIN = 5.0  # m from the crossing street's curb to an intersection mouth
CROSSING_DEPTH = 4.0  # m of ped crossing inside each mouth
CHAMFER = 4.0  # m cut off each inner corner of an intersection


@dataclass
class Road:
    start: Pose
    pieces: list[Piece]
    length: float
    n_lanes: int
    lane_width: float
    half_width: float
    from_int: int
    from_arm: int
    to_int: int  # -1 for a stub that ends at the map edge
    to_arm: int
    ref: np.ndarray  # (N, 3) x, y, yaw at dense stations
    fwd: list[int] = field(default_factory=list)  # lane ids, index = k (0 = innermost)
    bwd: list[int] = field(default_factory=list)


@dataclass
class Lane:
    token: str
    is_connector: bool
    start: Pose
    pieces: list[Piece]
    xy: np.ndarray  # (N, 2) dense centreline
    road: int = -1
    direction: int = 0  # +1 along the road's reference line, -1 against
    index: int = 0  # 0 = innermost
    offset: float = 0.0
    turn: str = ""  # connectors: straight / left / right
    intersection: int = -1  # connectors: where; lanes: where they end (-1 = map edge)
    arm: int = -1  # lanes: the arm of `intersection` they arrive through
    incoming: list[int] = field(default_factory=list)
    outgoing: list[int] = field(default_factory=list)
    yaw: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,) unwrapped heading
    seg: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N-1,) segment lengths
    kappa: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,) |curvature|

    def finish(self, yaw: np.ndarray) -> Lane:
        """Store the dense heading and derive segment lengths and curvature."""
        self.yaw = np.asarray(yaw, dtype=float)
        self.seg = np.linalg.norm(np.diff(self.xy, axis=0), axis=1)
        k = np.abs(np.diff(self.yaw)) / np.maximum(self.seg, 1e-9)
        self.kappa = np.maximum(np.concatenate([k[:1], k]), np.concatenate([k, k[-1:]]))
        return self


@dataclass
class Intersection:
    center: np.ndarray
    yaw: float
    street_hw: list[float]  # per arm: half-width of the street the arm belongs to
    mouth: list[float]  # per arm: distance of the mouth from the centre
    arms: dict[int, int] = field(default_factory=dict)  # arm -> road id
    incoming: dict[int, list[int]] = field(default_factory=dict)  # arm -> lane ids by k
    outgoing: dict[int, list[int]] = field(default_factory=dict)

    def to_global(self, arm: int, xi: float, eta: float) -> tuple[float, float]:
        """Point at (xi along arm ``arm``, eta to its left) in global metres."""
        u, n = _rot(self.yaw + arm * math.pi / 2)
        p = self.center + xi * u + eta * n
        return float(p[0]), float(p[1])


@dataclass
class SynthMap:
    location: str
    left_hand: bool
    roads: list[Road]
    lanes: list[Lane]
    intersections: list[Intersection]
    json_obj: dict[str, Any]

    @property
    def traffic_side(self) -> int:
        """+1 when traffic keeps left (lanes left of the reference line), -1 when right."""
        return 1 if self.left_hand else -1


class _Tokens:
    """32-hex tokens from a seeded generator, drawn in blocks."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.buffer: list[str] = []

    def __call__(self) -> str:
        if not self.buffer:
            raw = self.rng.bytes(16 * 256).hex()
            self.buffer = [raw[i : i + 32] for i in range(len(raw) - 32, -1, -32)]
        return self.buffer.pop()
