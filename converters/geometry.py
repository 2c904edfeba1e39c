"""Geometry shared by every converter: polylines, lane segmentation, lane labels.

Source-specific geometry (nuScenes arclines, ScenarioNet resampling) lives in the
converter of that source; everything here is source-agnostic and works on numpy arrays
of shape [..., 2] in metres. The geometry that baselines and metrics use too (angles,
polyline length, point-to-polyline distance) lives in :mod:`trajbench.core.geometry` and is
re-exported here.
"""

from __future__ import annotations

import numpy as np

from trajbench.core.geometry import point_to_polyline_distance as point_to_polyline_distance
from trajbench.core.geometry import polyline_length as polyline_length
from trajbench.core.geometry import wrap_angle as wrap_angle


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
