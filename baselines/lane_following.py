"""Lane following: drive along the nearby lane centrelines at the current speed.

Definition, per sample, in the batch's agent frame (current position p0, heading +y,
speed v = ||p0 - p1|| / dt as in :mod:`trajbench.baselines.physics`):

1. **Segments.** The batch's lane segments ``lane_points`` [L, P, 2] with their point
   masks (valid points first, in driving direction). Segments with fewer than two valid
   points are ignored.
2. **Successors.** Rebuilt from geometry: segment j follows segment i when j's first
   point lies within ``join_distance`` of i's last point and j's first direction is
   within ``join_angle`` of i's last direction. Consecutive segments of one lane share
   their joint point, so they always chain; a lane connector that starts where a lane
   ends chains the same way; a fork gives several successors. The batch's stored graph
   (``lane_predecessor``, one predecessor per segment) is not used: it keeps only one of
   a merge's incoming segments, so it lacks edges that geometry finds (on the ScenarioNet
   nuScenes-mini shards: 89,544 stored edges, all among the 104,934 geometric ones), and
   the few stored edges geometry rejects are turns sharper than ``join_angle`` (on a
   synthetic nuScenes conversion: 28 of 27,838, turning 61-180 degrees at the joint),
   which a constant-speed path should not follow.
3. **Start candidates.** Segments whose centreline passes within ``max_distance`` of p0
   and whose direction at the closest point is within ``max_heading_difference`` of the
   heading, except a segment that p0 has already driven past (p0 beyond its last
   point: its successor is the candidate there).
4. **Paths.** From each candidate, the path starts at the foot f of p0 on the segment
   (the closest centreline point; on the backward extension of the first piece when
   p0 lies before the segment's start) and runs along the centreline, then through
   successors (depth first, every branch of a fork its own path, no segment twice)
   until it is longer than the distance to drive (v * F * dt) or has no successor, at
   most ``max_paths_per_candidate`` paths each. Past the end of the known lanes (the
   converter crops them to a box around the target) a path goes on straight along its
   last direction.
5. **Trajectory.** x_n = C(v t_n) + max(0, 1 - t_n / merge_time) (p0 - f), with C(s)
   the path point at arc length s from f: constant speed along the centreline, and the
   offset of p0 from the centreline fading out linearly over ``merge_time`` (0 offset:
   the trajectory is exactly on the centreline).
6. **Score and probability.** score = exp(-d^2 / (2 sigma_d^2)) *
   exp(-dpsi^2 / (2 sigma_psi^2)) * exp(-|turn| / sigma_turn), where d is p0's distance
   to the start segment, dpsi the heading difference there and turn the heading change
   from the first to the last step of the trajectory (straighter paths first: they are
   the more common outcome). Modes closer than ``min_separation`` to a better-scored
   mode at every step are dropped as duplicates. The best ``num_modes`` are kept.
7. **Padding.** When fewer than ``num_modes`` lane modes exist, the remaining modes are
   the constant-velocity trajectory (:class:`trajbench.baselines.physics.ConstantVelocity`), each
   with score ``cv_score``. A sample with no candidate lane therefore gets only
   constant-velocity modes: that is part of this baseline's definition, and
   :meth:`LaneFollowing.lane_mode_counts` reports how many lane modes each sample got.

Probabilities are the scores normalised to sum to 1; modes are returned in decreasing
probability.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from trajbench.baselines.physics import DT, HEADING, batch_kinematics, constant_velocity
from trajbench.core.errors import ConfigError
from trajbench.core.geometry import polyline_length, project_point_to_polylines, wrap_angle
from trajbench.data import Batch
from trajbench.interface import Prediction


@dataclass(frozen=True)
class LaneFollowingConfig:
    max_distance: float = 4.0  # metres from p0 to a start segment's centreline
    max_heading_difference: float = np.pi / 4  # radians
    join_distance: float = 1.0  # metres between a segment's end and its successor's start
    join_angle: float = np.pi / 3  # radians between their directions
    max_paths_per_candidate: int = 8
    sigma_distance: float = 1.0  # metres
    sigma_heading: float = 0.25  # radians
    sigma_turn: float = 1.0  # radians
    min_separation: float = 0.5  # metres
    merge_time: float = 2.0  # seconds for the offset from the centreline to decay
    cv_score: float = 0.05

    def __post_init__(self) -> None:
        positive = {
            "max_distance": self.max_distance,
            "max_heading_difference": self.max_heading_difference,
            "join_distance": self.join_distance,
            "join_angle": self.join_angle,
            "sigma_distance": self.sigma_distance,
            "sigma_heading": self.sigma_heading,
            "sigma_turn": self.sigma_turn,
            "cv_score": self.cv_score,
            "merge_time": self.merge_time,
        }
        for name, value in positive.items():
            if not value > 0:
                raise ConfigError(f"lane following: {name} must be > 0, got {value}")
        if self.max_paths_per_candidate < 1:
            raise ConfigError("lane following: max_paths_per_candidate must be >= 1")
        if self.min_separation < 0:
            raise ConfigError("lane following: min_separation must be >= 0")


def _direction(vector: np.ndarray) -> float:
    return float(np.arctan2(vector[1], vector[0]))


def _along(path: np.ndarray, arc: np.ndarray) -> np.ndarray:
    """Points at arc lengths ``arc`` along ``path`` [N, 2], straight on past its end."""
    piece = np.diff(path, axis=0)
    length = np.linalg.norm(piece, axis=1)
    keep = length > 1e-9
    if not keep.any():
        return np.repeat(path[:1], len(arc), axis=0)
    piece, length = piece[keep], length[keep]
    points = np.concatenate([path[:1], path[:1] + np.cumsum(piece, axis=0)])
    cumulative = np.concatenate([[0.0], np.cumsum(length)])
    x = np.interp(arc, cumulative, points[:, 0])
    y = np.interp(arc, cumulative, points[:, 1])
    out = np.stack([x, y], axis=1)
    beyond = arc > cumulative[-1]
    if beyond.any():
        heading = piece[-1] / length[-1]
        out[beyond] = points[-1] + (arc[beyond] - cumulative[-1])[:, None] * heading
    return out


class LaneFollowing:
    """Follow the nearest lane centrelines at the current speed; one mode per lane path."""

    name = "lane following"

    def __init__(self, config: LaneFollowingConfig | None = None) -> None:
        self.config = config or LaneFollowingConfig()

    # ----------------------------------------------------------------- per sample

    def _successors(self, segments: list[np.ndarray]) -> list[list[int]]:
        cfg = self.config
        if not segments:
            return []
        firsts = np.stack([s[0] for s in segments])
        lasts = np.stack([s[-1] for s in segments])
        first_dir = np.array([_direction(s[1] - s[0]) for s in segments])
        last_dir = np.array([_direction(s[-1] - s[-2]) for s in segments])
        gap = np.linalg.norm(lasts[:, None] - firsts[None], axis=-1)  # [i, j]
        turn = np.abs(wrap_angle(first_dir[None] - last_dir[:, None]))
        linked = (gap <= cfg.join_distance) & (turn <= cfg.join_angle)
        np.fill_diagonal(linked, False)
        # nearest successor first, so a truncated branch set keeps the closest joins
        return [
            [int(j) for j in np.flatnonzero(row)[np.argsort(gap[i, row], kind="stable")]]
            for i, row in enumerate(linked)
        ]

    def _paths_from(
        self,
        start: int,
        foot: np.ndarray,
        piece: int,
        segments: list[np.ndarray],
        successors: list[list[int]],
        needed: float,
    ) -> list[np.ndarray]:
        """Centreline polylines from ``foot`` (on piece ``piece`` of segment ``start``) on."""
        limit = self.config.max_paths_per_candidate
        head = np.concatenate([foot[None], segments[start][piece + 1 :]])
        done: list[np.ndarray] = []
        # stack of (points so far, length so far, last segment, visited segments)
        stack: list[tuple[list[np.ndarray], float, int, frozenset[int]]] = [
            ([head], polyline_length(head), start, frozenset([start]))
        ]
        while stack and len(done) < limit:
            parts, length, last, visited = stack.pop()
            nexts = [j for j in successors[last] if j not in visited]
            if length >= needed or not nexts:
                done.append(np.concatenate(parts))
                continue
            # push in reverse so the nearest successor is expanded first
            for j in reversed(nexts):
                seg = segments[j]
                stack.append((parts + [seg], length + polyline_length(seg), j, visited | {j}))
        return done

    def _lane_modes(
        self,
        origin: np.ndarray,
        speed: float,
        points: np.ndarray,
        point_mask: np.ndarray,
        steps: int,
        heading: float = HEADING,
        dt: float = DT,
    ) -> tuple[list[np.ndarray], list[float]]:
        cfg = self.config
        segments = [points[i][point_mask[i]] for i in range(len(points))]
        segments = [s.astype(np.float64) for s in segments if len(s) >= 2]
        if not segments:
            return [], []
        successors = self._successors(segments)
        arc = speed * dt * np.arange(1, steps + 1, dtype=np.float64)
        needed = float(arc[-1]) + 1e-6
        modes: list[np.ndarray] = []
        scores: list[float] = []
        distances, pieces, directions, feet = project_point_to_polylines(origin, segments)
        heading_gaps = np.abs(wrap_angle(directions - heading))
        merge = np.clip(1.0 - dt * np.arange(1, steps + 1) / cfg.merge_time, 0.0, 1.0)
        for index in range(len(segments)):
            distance, piece = float(distances[index]), int(pieces[index])
            heading_gap = float(heading_gaps[index])
            if distance > cfg.max_distance or heading_gap > cfg.max_heading_difference:
                continue
            segment = segments[index]
            if piece == len(segment) - 2:
                # p0 past the segment's end: its successor, not this one, is where p0 is
                along_end = float(np.dot(origin - segment[-1], segment[-1] - segment[-2]))
                if along_end > 1e-9:
                    continue
            prior = np.exp(
                -(distance**2) / (2 * cfg.sigma_distance**2)
                - heading_gap**2 / (2 * cfg.sigma_heading**2)
            )
            foot = feet[index]
            first_piece = segment[1] - segment[0]
            along_start = float(np.dot(origin - segment[0], first_piece))
            if piece == 0 and along_start < 0:
                # p0 before the segment's start: its foot on the first piece's extension,
                # so the offset is purely lateral and the distance ahead counts as driven
                foot = (
                    segment[0] + along_start / float(np.dot(first_piece, first_piece)) * first_piece
                )
            offset = origin - foot
            for path in self._paths_from(index, foot, piece, segments, successors, needed):
                trajectory = _along(path, arc) + merge[:, None] * offset
                moves = np.diff(np.concatenate([origin[None], trajectory]), axis=0)
                moving = np.linalg.norm(moves, axis=1) > 1e-6
                turn = 0.0
                if moving.sum() >= 2:
                    first, last = moves[moving][0], moves[moving][-1]
                    turn = float(np.abs(wrap_angle(_direction(last) - _direction(first))))
                modes.append(trajectory)
                scores.append(float(prior * np.exp(-turn / cfg.sigma_turn)))
        return modes, scores

    def _deduplicate(
        self, modes: list[np.ndarray], scores: list[float], keep: int
    ) -> tuple[list[np.ndarray], list[float]]:
        order = np.argsort(-np.asarray(scores), kind="stable")
        kept: list[np.ndarray] = []
        kept_scores: list[float] = []
        for i in order:
            mode = modes[int(i)]
            duplicate = any(
                np.max(np.linalg.norm(mode - other, axis=1)) < self.config.min_separation
                for other in kept
            )
            if not duplicate:
                kept.append(mode)
                kept_scores.append(scores[int(i)])
            if len(kept) == keep:
                break
        return kept, kept_scores

    # ----------------------------------------------------------------- batch

    def _predict_numpy(
        self, batch: Batch, num_modes: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if num_modes < 1:
            raise ConfigError(f"num_modes must be >= 1, got {num_modes}")
        steps = int(batch.future.shape[1])
        kin = batch_kinematics(batch)
        cv = constant_velocity(kin, steps, batch.step_s)
        points = batch.lane_points.detach().cpu().numpy().astype(np.float64)
        point_mask = (batch.lane_point_mask & batch.lane_mask[..., None]).detach().cpu().numpy()
        b = batch.size
        trajectories = np.zeros((b, num_modes, steps, 2))
        probabilities = np.zeros((b, num_modes))
        lane_counts = np.zeros(b, dtype=np.int64)
        for i in range(b):
            modes, scores = self._lane_modes(
                kin.position[i],
                float(kin.speed[i]),
                points[i],
                point_mask[i],
                steps,
                float(kin.heading[i]),
                batch.step_s,
            )
            modes, scores = self._deduplicate(modes, scores, num_modes)
            lane_counts[i] = len(modes)
            while len(modes) < num_modes:
                modes.append(cv[i])
                scores.append(self.config.cv_score)
            score = np.asarray(scores)
            order = np.argsort(-score, kind="stable")
            trajectories[i] = np.stack(modes)[order]
            probabilities[i] = score[order] / score.sum()
        return trajectories, probabilities, lane_counts

    def lane_mode_counts(self, batch: Batch, num_modes: int) -> np.ndarray:
        """[B]: how many of the ``num_modes`` modes follow a lane (the rest are CV)."""
        return self._predict_numpy(batch, num_modes)[2]

    def predict(self, batch: Batch, num_modes: int) -> Prediction:
        trajectories, probabilities, _ = self._predict_numpy(batch, num_modes)
        device = batch.future.device
        return Prediction(
            trajectories=torch.as_tensor(trajectories, dtype=torch.float32, device=device),
            probabilities=torch.as_tensor(probabilities, dtype=torch.float32, device=device),
        )
