"""Geometry shared by every converter: polylines, lane segmentation, lane labels.

Source-specific geometry (nuScenes arclines, ScenarioNet resampling) lives in the
converter of that source; everything here is source-agnostic and works on numpy arrays
of shape [..., 2] in metres.
"""

from __future__ import annotations

import numpy as np


def polyline_length(points: np.ndarray) -> float:
    """Sum of ||p_{i+1} - p_i|| over the polyline."""
    if len(points) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(points[:, :2], axis=0), axis=1).sum())


def resample_polyline(points: np.ndarray, resolution: float) -> np.ndarray:
    """Evenly spaced points along a polyline, endpoints kept.

    A polyline of arc length ``s`` becomes ``ceil(s / resolution) + 1`` points at equal
    arc-length spacing (the rule nuScenes uses for its arclines), so spacing <= resolution.
    """
    pts = np.asarray(points, dtype=np.float64)[:, :2]
    if len(pts) < 2:
        return pts.copy()
    step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    keep = np.concatenate([[True], step > 1e-9])  # drop repeated points
    pts, cumulative = pts[keep], np.concatenate([[0.0], np.cumsum(step[step > 1e-9])])
    total = cumulative[-1]
    if total <= 1e-9:
        return pts[:1].copy()
    count = int(np.ceil(total / resolution - 1e-9)) + 1
    targets = np.linspace(0.0, total, count)
    x = np.interp(targets, cumulative, pts[:, 0])
    y = np.interp(targets, cumulative, pts[:, 1])
    return np.stack([x, y], axis=1)


def split_polyline(points: np.ndarray, segment_points: int) -> list[np.ndarray]:
    """Cut a discretised centreline into consecutive segments of ``segment_points`` points.

    Neighbouring segments share their joint point (segment i ends where i+1 starts),
    so the segments chain without gaps; the last segment may be shorter (>= 2 points).
    A polyline of one point gives one one-point segment.
    """
    if segment_points < 2:
        raise ValueError("segment_points must be >= 2")
    pts = np.asarray(points, dtype=np.float64)[:, :2]
    if len(pts) <= segment_points:
        return [pts]
    stride = segment_points - 1
    segments = []
    for start in range(0, len(pts) - 1, stride):
        segments.append(pts[start : start + segment_points])
    return segments


def point_to_polyline_distance(
    points: np.ndarray, polylines: np.ndarray, point_mask: np.ndarray
) -> np.ndarray:
    """Euclidean distance from each query point to each masked polyline.

    points [Q, 2]; polylines [L, P, 2] with point_mask [L, P] (valid points first).
    Returns [Q, L]: the minimum over the polyline's pieces of the point-to-line-segment
    distance; a one-point polyline uses the point distance; an empty one gives +inf.
    """
    # x and y kept apart: no reductions over a trailing axis of 2, few [Q, L, P-1] temporaries
    q = np.asarray(points, dtype=np.float64)
    lines = np.asarray(polylines, dtype=np.float64)
    mask = np.asarray(point_mask, bool)
    if lines.shape[0] and lines.shape[1] >= 2:
        sx, sy = lines[:, :-1, 0], lines[:, :-1, 1]  # piece starts [L, P-1]
        ex, ey = lines[:, 1:, 0] - sx, lines[:, 1:, 1] - sy  # piece directions
        length2 = np.maximum(ex * ex + ey * ey, 1e-12)
        dx = q[:, 0, None, None] - sx  # [Q, L, P-1]
        dy = q[:, 1, None, None] - sy
        t = (dx * ex + dy * ey) / length2
        np.clip(t, 0.0, 1.0, out=t)
        dx -= t * ex  # offset from the closest point of the piece
        dy -= t * ey
        squared = dx * dx
        squared += dy * dy
        squared = np.where(mask[:, :-1] & mask[:, 1:], squared, np.inf)
        distance = np.sqrt(squared.min(axis=-1))
    else:
        distance = np.full((q.shape[0], lines.shape[0]), np.inf)
    # one-point polylines have no pieces: fall back to the distance to that point
    single = mask.sum(axis=1) == 1
    if np.any(single):
        point_distance = np.linalg.norm(q[:, None, :] - lines[None, :, 0, :], axis=-1)
        distance = np.where(single[None], point_distance, distance)
    return distance


def nearest_segment_labels(
    future: np.ndarray,
    future_mask: np.ndarray,
    lane_points: np.ndarray,
    lane_point_mask: np.ndarray,
) -> np.ndarray:
    """The paper's lane-aware supervision: per future step, the nearest lane segment.

    label_t = argmin_l d(l, y_t), d = distance from the true position y_t to segment l's
    centreline polyline. -1 where the step is masked or the sample has no segments.
    """
    labels = np.full(len(future), -1, dtype=np.int32)
    if len(lane_points) == 0:
        return labels
    distance = point_to_polyline_distance(future, lane_points, lane_point_mask)
    best = np.argmin(distance, axis=1).astype(np.int32)
    valid = np.asarray(future_mask, bool) & np.isfinite(distance.min(axis=1))
    labels[valid] = best[valid]
    return labels


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def yaw_from_quaternion(quaternion: np.ndarray) -> np.ndarray:
    """Yaw of quaternions [w, x, y, z] (..., 4): the angle of the rotated x axis in the xy plane.

    yaw = atan2(2 (w z + x y), w^2 + x^2 - y^2 - z^2), the nuScenes devkit's
    ``quaternion_yaw``. The form is scale-free, so like the devkit (which normalises
    first) it gives the same yaw for the not-quite-unit quaternions that rounded files
    hold; for a unit quaternion it equals atan2(2 (w z + x y), 1 - 2 (y^2 + z^2)).
    """
    q = np.asarray(quaternion, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)
