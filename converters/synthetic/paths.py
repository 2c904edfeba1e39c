"""Paths made of straights and arcs: sampling, offsets and ``arcline_path_3`` records.

A path is a start pose (x, y, yaw) and a list of :class:`Piece` (a straight, or an arc
of one radius turning left or right). Lanes are parallel offsets of their street's
reference path (:func:`offset_pieces`), so every lane and connector stays an exact list
of straights and arcs, written as map-expansion ``arcline_path_3`` records
(:func:`arclines`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from trajbench.core.geometry import wrap_angle

STRAIGHT_RADIUS = 999.999  # the map expansion's radius for an arcline without arcs


@dataclass(frozen=True)
class Piece:
    """One piece of a path: ``turn`` +1 left arc, -1 right arc, 0 straight."""

    turn: int
    radius: float
    length: float


Pose = tuple[float, float, float]


def _advance(pose: Pose, piece: Piece, ds: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses at distances ``ds`` along ``piece`` from ``pose``.

    Straight: p = p0 + ds (cos y0, sin y0). Arc of curvature k = turn / radius:
    yaw = y0 + k ds, x = x0 + (sin yaw - sin y0) / k, y = y0 - (cos yaw - cos y0) / k.
    Yaw is kept unwrapped.
    """
    x0, y0, yaw0 = pose
    if piece.turn == 0:
        return x0 + ds * math.cos(yaw0), y0 + ds * math.sin(yaw0), np.full(ds.shape, yaw0)
    k = piece.turn / piece.radius
    yaw = yaw0 + k * ds
    return x0 + (np.sin(yaw) - math.sin(yaw0)) / k, y0 - (np.cos(yaw) - math.cos(yaw0)) / k, yaw


def path_length(pieces: Iterable[Piece]) -> float:
    return float(sum(p.length for p in pieces))


def path_end(start: Pose, pieces: Iterable[Piece]) -> Pose:
    pose = start
    for p in pieces:
        x, y, yaw = _advance(pose, p, np.array([p.length]))
        pose = (float(x[0]), float(y[0]), float(yaw[0]))
    return pose


def sample_path(
    start: Pose, pieces: list[Piece], stations: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x, y, yaw at the given (sorted, non-negative) arc lengths along the path."""
    stations = np.asarray(stations, dtype=float)
    xs, ys, yaws = np.empty_like(stations), np.empty_like(stations), np.empty_like(stations)
    pose, base = start, 0.0
    for i, piece in enumerate(pieces):
        end = base + piece.length
        mask = stations >= base if i == len(pieces) - 1 else (stations >= base) & (stations < end)
        if mask.any():
            xs[mask], ys[mask], yaws[mask] = _advance(pose, piece, stations[mask] - base)
        pose = path_end(pose, [piece])
        base = end
    return xs, ys, yaws


def dense_stations(length: float, step: float) -> np.ndarray:
    return np.linspace(0.0, length, max(1, math.ceil(length / step)) + 1)


def outline_stations(pieces: list[Piece]) -> np.ndarray:
    """Stations for polygon outlines: the two ends of the path and, between them, the
    midpoints of its pieces cut into steps of at most 4 degrees and 6 m (arcs) or whole
    (straights); never an inner piece end.

    A lane polygon's exterior runs along one such boundary and back along the other
    (:mod:`~trajbench.converters.synthetic.map_json`). Inner piece ends are avoided because that
    is where two ``arcline_path_3`` records meet: the devkit's discretised centreline
    holds the meeting point twice (up to rounding), a zero-length step without a
    direction, and a polygon node nearest to it could not be put on a side of the lane
    (trajdata's reading of lane edges, see tests/test_lane_polygons.py).
    """
    cuts = _piece_cuts(pieces)
    return np.concatenate([[0.0], 0.5 * (cuts[1:] + cuts[:-1]), [cuts[-1]]])


def _piece_cuts(pieces: list[Piece]) -> np.ndarray:
    """Piece ends, and arcs cut every <= 4 degrees and <= 6 m."""
    out, base = [0.0], 0.0
    for p in pieces:
        n = (
            1
            if p.turn == 0
            else max(
                1, math.ceil(math.degrees(p.length / p.radius) / 4.0), math.ceil(p.length / 6.0)
            )
        )
        out.extend(np.linspace(base, base + p.length, n + 1)[1:].tolist())
        base += p.length
    return np.array(out)


def offset_pieces(pieces: list[Piece], d: float) -> list[Piece]:
    """The path at lateral offset d (positive = left): arc radius r -> r - turn * d."""
    out = []
    for p in pieces:
        if p.turn == 0:
            out.append(p)
            continue
        r = p.radius - p.turn * d
        if r < 1.0:
            raise ValueError(f"offset {d} m leaves an arc of radius {p.radius} m with radius {r} m")
        out.append(Piece(p.turn, r, p.length * r / p.radius))
    return out


def reverse_pieces(pieces: list[Piece]) -> list[Piece]:
    """The same path driven the other way: order reversed, left and right swapped."""
    return [Piece(-p.turn, p.radius, p.length) for p in reversed(pieces)]


def arclines(start: Pose, pieces: list[Piece]) -> list[dict[str, Any]]:
    """``arcline_path_3`` records for a path: greedy groups of (arc?, straight?, arc?) of one radius.

    A record's pose at length s is its start pose moved by its pieces in order: the first
    ``segment_length[0]`` metres on an arc turning as the shape's first letter says
    (L = left = counter-clockwise), then ``segment_length[1]`` straight ('S'), then
    ``segment_length[2]`` on an arc as the third letter says; all arcs of a record share
    ``radius``. Zero-length pieces carry no turn; a record with no arc has radius 999.999.
    """
    records: list[dict[str, Any]] = []
    pose, i, n = start, 0, len(pieces)
    while i < n:
        first: Piece | None = None
        straight = 0.0
        last: Piece | None = None
        if pieces[i].turn != 0:
            first = pieces[i]
            i += 1
        if i < n and pieces[i].turn == 0:
            straight = pieces[i].length
            i += 1
        if (
            i < n
            and pieces[i].turn != 0
            and (first is None or math.isclose(pieces[i].radius, first.radius, rel_tol=1e-9))
        ):
            last = pieces[i]
            i += 1
        group = [
            p
            for p in (first, Piece(0, 0.0, straight) if straight > 0 else None, last)
            if p is not None
        ]
        end = path_end(pose, group)
        arc = first or last
        letter_first = "L" if (first or last or Piece(1, 1.0, 0.0)).turn > 0 else "R"
        letter_last = "L" if (last or first or Piece(1, 1.0, 0.0)).turn > 0 else "R"
        records.append(
            {
                "start_pose": [
                    round(pose[0], 6),
                    round(pose[1], 6),
                    round(float(wrap_angle(pose[2])), 9),
                ],
                "end_pose": [
                    round(end[0], 6),
                    round(end[1], 6),
                    round(float(wrap_angle(end[2])), 9),
                ],
                "shape": f"{letter_first}S{letter_last}",
                "radius": round(arc.radius, 6) if arc is not None else STRAIGHT_RADIUS,
                "segment_length": [
                    round(first.length, 6) if first else 0.0,
                    round(straight, 6),
                    round(last.length, 6) if last else 0.0,
                ],
            }
        )
        pose = end
    return records


def _rot(yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit vector along ``yaw`` and its left normal."""
    u = np.array([math.cos(yaw), math.sin(yaw)])
    return u, np.array([-u[1], u[0]])
