"""Plane geometry shared by converters, baselines and metrics (numpy only, metres, radians).

A ground module: it imports nothing from trajbench, so every layer may use it.

- angles: :func:`wrap_angle`;
- frames: :func:`rotation_matrix`, :func:`to_local`, :func:`to_global` (one sample) and
  :func:`to_global_batch` (a batch of samples, each with its own origin and rotation);
- polylines: :func:`polyline_length`, :func:`point_to_polyline_distance` (many points, the
  distance only) and :func:`project_point_to_polylines` (one point: distance, piece, piece
  direction and foot point), both built on one projection onto pieces.

Polylines are arrays [P, 2]; a batch of polylines is [L, P, 2] with a point mask [L, P]
(valid points first). Piece i of a polyline runs from p_i to p_{i+1}.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from trajbench.core.arrays import NDArrayAny

# --------------------------------------------------------------------------- angles


def wrap_angle(angle: NDArrayAny | float) -> NDArrayAny:
    """Wrap to [-pi, pi): (a + pi) mod 2 pi - pi."""
    result: NDArrayAny = (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi
    return result


# --------------------------------------------------------------------------- frames


def rotation_matrix(theta: float) -> NDArrayAny:
    """R(theta) = [[cos, -sin], [sin, cos]] (counter-clockwise by theta)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def to_local(
    points: NDArrayAny, origin: Sequence[float] | NDArrayAny, rotation: float
) -> NDArrayAny:
    """local = R(rotation) @ (global - origin), for points of shape [..., 2]."""
    shifted = np.asarray(points, dtype=np.float64)[..., :2] - np.asarray(
        origin[:2], dtype=np.float64
    )
    result: NDArrayAny = shifted @ rotation_matrix(rotation).T
    return result


def to_global(
    points: NDArrayAny, origin: Sequence[float] | NDArrayAny, rotation: float
) -> NDArrayAny:
    """global = R(-rotation) @ local + origin: the inverse of :func:`to_local`."""
    local = np.asarray(points, dtype=np.float64)[..., :2]
    result: NDArrayAny = local @ rotation_matrix(-rotation).T + np.asarray(
        origin[:2], dtype=np.float64
    )
    return result


def to_global_batch(points: NDArrayAny, origin: NDArrayAny, rotation: NDArrayAny) -> NDArrayAny:
    """Per-sample frames to global: g_b = R(-theta_b) @ x_b + origin_b, for a whole batch.

    ``points`` [B, ..., 2] (e.g. trajectories [B, K, F, 2]), ``origin`` [B, 2], ``rotation``
    [B]; the inverse of :func:`to_local` sample by sample, written out as
    g_x = cos(-theta) x - sin(-theta) y + o_x, g_y = sin(-theta) x + cos(-theta) y + o_y.
    """
    pts = np.asarray(points, dtype=np.float64)
    org = np.asarray(origin, dtype=np.float64)
    theta = np.asarray(rotation, dtype=np.float64)
    extra = (slice(None),) + (None,) * (pts.ndim - 2)  # [B] -> [B, 1, ..., 1]
    c, s = np.cos(-theta)[extra], np.sin(-theta)[extra]
    x, y = pts[..., 0], pts[..., 1]
    gx = c * x - s * y + org[(slice(None), 0) + extra[1:]]
    gy = s * x + c * y + org[(slice(None), 1) + extra[1:]]
    return np.stack([gx, gy], axis=-1)


# --------------------------------------------------------------------------- polylines


def polyline_length(points: NDArrayAny) -> float:
    """Sum of ||p_{i+1} - p_i|| over the polyline [P, >=2] (0 for fewer than two points)."""
    if len(points) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(points[:, :2], axis=0), axis=1).sum())


def _project_onto_pieces(
    qx: NDArrayAny, qy: NDArrayAny, lines: NDArrayAny
) -> tuple[NDArrayAny, NDArrayAny, NDArrayAny, NDArrayAny, NDArrayAny]:
    """The foot of each query point on each piece of each polyline.

    ``qx``, ``qy`` [Q, 1, 1]; ``lines`` [L, P, 2] (P >= 2). With piece start s_i = p_i and
    direction e_i = p_{i+1} - p_i, the foot is s_i + t e_i with
    t = clip(((q - s_i) . e_i) / max(|e_i|^2, 1e-12), 0, 1).
    Returns (dx, dy, ex, ey, t): q - s_i [Q, L, P-1], e_i [L, P-1] and t [Q, L, P-1].
    x and y are kept apart: no reductions over a trailing axis of 2, few temporaries.
    """
    sx, sy = lines[:, :-1, 0], lines[:, :-1, 1]
    ex, ey = lines[:, 1:, 0] - sx, lines[:, 1:, 1] - sy
    length2 = np.maximum(ex * ex + ey * ey, 1e-12)
    dx = qx - sx
    dy = qy - sy
    t = (dx * ex + dy * ey) / length2
    np.clip(t, 0.0, 1.0, out=t)
    return dx, dy, ex, ey, t


def point_to_polyline_distance(
    points: NDArrayAny, polylines: NDArrayAny, point_mask: NDArrayAny
) -> NDArrayAny:
    """Euclidean distance from each query point to each masked polyline.

    points [Q, 2]; polylines [L, P, 2] with point_mask [L, P] (valid points first).
    Returns [Q, L]: the minimum over the polyline's pieces of ||q - s_i - t e_i|| (see
    :func:`_project_onto_pieces`); a one-point polyline uses the point distance; an
    empty one gives +inf.
    """
    q = np.asarray(points, dtype=np.float64)
    lines = np.asarray(polylines, dtype=np.float64)
    mask = np.asarray(point_mask, bool)
    if lines.shape[0] and lines.shape[1] >= 2:
        dx, dy, ex, ey, t = _project_onto_pieces(q[:, 0, None, None], q[:, 1, None, None], lines)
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
    result: NDArrayAny = distance
    return result


def project_point_to_polylines(
    point: NDArrayAny, polylines: Sequence[NDArrayAny]
) -> tuple[NDArrayAny, NDArrayAny, NDArrayAny, NDArrayAny]:
    """The closest point of each polyline to one point.

    ``point`` [2]; ``polylines`` a non-empty list of S polylines [P_s >= 2, 2]. For each
    polyline: the foot f = s_i + t e_i on the piece i closest to the point (see
    :func:`_project_onto_pieces`; the first such piece on a tie). Returns
    (distance ||point - f|| [S], piece index i [S], piece direction atan2(e_i) [S], f [S, 2]).
    """
    size = max(len(s) for s in polylines)
    padded = np.zeros((len(polylines), size, 2))
    valid = np.zeros((len(polylines), size), dtype=bool)
    for i, s in enumerate(polylines):
        padded[i, : len(s)] = s
        valid[i, : len(s)] = True
    p = np.asarray(point, dtype=np.float64)
    _, _, ex, ey, t = _project_onto_pieces(p[0, None, None, None], p[1, None, None, None], padded)
    t = t[0]
    closest = np.stack([padded[:, :-1, 0] + t * ex, padded[:, :-1, 1] + t * ey], axis=-1)
    piece_valid = valid[:, :-1] & valid[:, 1:]
    distance = np.where(piece_valid, np.linalg.norm(p - closest, axis=-1), np.inf)
    index = np.argmin(distance, axis=1)
    rows = np.arange(len(polylines))
    return (
        distance[rows, index],
        index,
        np.arctan2(ey[rows, index], ex[rows, index]),
        closest[rows, index],
    )
