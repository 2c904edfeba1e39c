"""trajbench.core.geometry: the one copy of the shared geometry gives, bit for bit, what each
former copy gave (the references below are those copies as they were before the move)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trajbench import schema
from trajbench.core import geometry

# ----------------------------------------------------------- the former copies, verbatim


def _wrap_physics(angle: np.ndarray) -> np.ndarray:  # baselines/physics.py
    return (angle + np.pi) % (2 * np.pi) - np.pi


def _wrap_lane_following(angle: np.ndarray | float) -> np.ndarray:  # baselines/lane_following.py
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def _path_length_scenarionet(points: np.ndarray) -> float:  # converters/scenarionet.py
    if len(points) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def _length_lane_following(polyline: np.ndarray) -> float:  # baselines/lane_following.py
    return float(np.linalg.norm(np.diff(polyline, axis=0), axis=1).sum())


def _point_to_polyline_distance_converters(
    points: np.ndarray, polylines: np.ndarray, point_mask: np.ndarray
) -> np.ndarray:  # converters/geometry.py
    q = np.asarray(points, dtype=np.float64)
    lines = np.asarray(polylines, dtype=np.float64)
    mask = np.asarray(point_mask, bool)
    if lines.shape[0] and lines.shape[1] >= 2:
        sx, sy = lines[:, :-1, 0], lines[:, :-1, 1]
        ex, ey = lines[:, 1:, 0] - sx, lines[:, 1:, 1] - sy
        length2 = np.maximum(ex * ex + ey * ey, 1e-12)
        dx = q[:, 0, None, None] - sx
        dy = q[:, 1, None, None] - sy
        t = (dx * ex + dy * ey) / length2
        np.clip(t, 0.0, 1.0, out=t)
        dx -= t * ex
        dy -= t * ey
        squared = dx * dx
        squared += dy * dy
        squared = np.where(mask[:, :-1] & mask[:, 1:], squared, np.inf)
        distance = np.sqrt(squared.min(axis=-1))
    else:
        distance = np.full((q.shape[0], lines.shape[0]), np.inf)
    single = mask.sum(axis=1) == 1
    if np.any(single):
        point_distance = np.linalg.norm(q[:, None, :] - lines[None, :, 0, :], axis=-1)
        distance = np.where(single[None], point_distance, distance)
    return distance


def _project_all_lane_following(
    point: np.ndarray, segments: list[np.ndarray]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # baselines/lane_following.py
    size = max(len(s) for s in segments)
    padded = np.zeros((len(segments), size, 2))
    valid = np.zeros((len(segments), size), dtype=bool)
    for i, s in enumerate(segments):
        padded[i, : len(s)] = s
        valid[i, : len(s)] = True
    start, end = padded[:, :-1], padded[:, 1:]
    piece_valid = valid[:, :-1] & valid[:, 1:]
    piece = end - start
    length2 = np.maximum(np.sum(piece**2, axis=-1), 1e-12)
    t = np.clip(np.sum((point - start) * piece, axis=-1) / length2, 0.0, 1.0)
    closest = start + t[..., None] * piece
    distance = np.where(piece_valid, np.linalg.norm(point - closest, axis=-1), np.inf)
    index = np.argmin(distance, axis=1)
    rows = np.arange(len(segments))
    chosen = piece[rows, index]
    return (
        distance[rows, index],
        index,
        np.arctan2(chosen[:, 1], chosen[:, 0]),
        closest[rows, index],
    )


def _to_global_trajectories_metrics(
    traj: np.ndarray, org: np.ndarray, theta: np.ndarray
) -> np.ndarray:
    c, s = np.cos(-theta), np.sin(-theta)  # trajbench/metrics.py
    x, y = traj[..., 0], traj[..., 1]
    c, s = c[:, None, None], s[:, None, None]
    gx = c * x - s * y + org[:, 0, None, None]
    gy = s * x + c * y + org[:, 1, None, None]
    return np.stack([gx, gy], axis=-1)


# --------------------------------------------------------------------------- inputs


def _polylines(rng: np.random.Generator, grid: bool) -> tuple[np.ndarray, np.ndarray]:
    """[L, P, 2] polylines with a valid-points-first mask; on a grid, ties are exact."""
    lines, points = int(rng.integers(1, 9)), int(rng.integers(2, 8))
    if grid:
        steps = rng.integers(-2, 3, size=(lines, points, 2)).astype(np.float64)
        poly = np.cumsum(steps, axis=1) + rng.integers(-5, 6, size=(lines, 1, 2))
    else:
        poly = np.cumsum(rng.normal(scale=3.0, size=(lines, points, 2)), axis=1)
    counts = rng.integers(0, points + 1, size=lines)
    mask = np.arange(points)[None] < counts[:, None]
    return np.where(mask[..., None], poly, 0.0), mask


@pytest.mark.parametrize("seed", range(40))
def test_projection_equals_both_former_copies(seed: int) -> None:
    rng = np.random.default_rng(seed)
    grid = seed % 2 == 0
    poly, mask = _polylines(rng, grid)
    queries = (
        rng.integers(-8, 9, size=(16, 2)).astype(np.float64)
        if grid
        else rng.normal(scale=6, size=(16, 2))
    )
    np.testing.assert_array_equal(
        geometry.point_to_polyline_distance(queries, poly, mask),
        _point_to_polyline_distance_converters(queries, poly, mask),
    )
    segments = [poly[i][mask[i]] for i in range(len(poly))]
    segments = [s for s in segments if len(s) >= 2]
    if not segments:
        return
    for point in queries[:6]:
        for point_dtype in (np.float64, np.float32):
            p = point.astype(point_dtype)
            new = geometry.project_point_to_polylines(p, segments)
            old = _project_all_lane_following(p, segments)
            for got, want in zip(new, old, strict=True):
                np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("seed", range(10))
def test_wrap_and_length_equal_former_copies(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    angles = rng.uniform(-20, 20, size=64)
    angles[:4] = [-np.pi, np.pi, 0.0, 3 * np.pi]
    np.testing.assert_array_equal(geometry.wrap_angle(angles), _wrap_physics(angles))
    np.testing.assert_array_equal(geometry.wrap_angle(angles), _wrap_lane_following(angles))
    assert float(geometry.wrap_angle(7.0)) == float(_wrap_lane_following(7.0))
    assert np.all((geometry.wrap_angle(angles) >= -np.pi) & (geometry.wrap_angle(angles) < np.pi))
    for points in (0, 1, 2, int(rng.integers(3, 30))):
        line = rng.normal(scale=5, size=(points, 2))
        assert geometry.polyline_length(line) == _path_length_scenarionet(line)
        assert geometry.polyline_length(line) == _length_lane_following(line)
    assert geometry.polyline_length(np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 5.0]])) == 6.0


@pytest.mark.parametrize("seed", range(5))
def test_batched_to_global_equals_metrics_copy_and_inverts_to_local(seed: int) -> None:
    rng = np.random.default_rng(200 + seed)
    b, k, f = 4, 3, 12
    local = rng.normal(scale=10, size=(b, k, f, 2))
    origin = rng.normal(scale=500, size=(b, 2))
    rotation = rng.uniform(-np.pi, np.pi, size=b)
    batched = geometry.to_global_batch(local, origin, rotation)
    np.testing.assert_array_equal(batched, _to_global_trajectories_metrics(local, origin, rotation))
    for i in range(b):
        np.testing.assert_allclose(
            batched[i], geometry.to_global(local[i], origin[i], rotation[i]), atol=1e-9
        )
        np.testing.assert_allclose(
            schema.to_local(batched[i], origin[i], rotation[i]), local[i], atol=1e-9
        )
    # other ranks: one point per sample [B, 2] and paths [B, F, 2]
    np.testing.assert_allclose(
        geometry.to_global_batch(local[:, 0, 0], origin, rotation), batched[:, 0, 0]
    )
    np.testing.assert_allclose(
        geometry.to_global_batch(local[:, 0], origin, rotation), batched[:, 0]
    )


def test_schema_and_converters_reexport_the_one_copy() -> None:
    from converters import geometry as converter_geometry

    assert schema.to_global is geometry.to_global and schema.to_local is geometry.to_local
    assert converter_geometry.wrap_angle is geometry.wrap_angle
    assert converter_geometry.polyline_length is geometry.polyline_length
    assert converter_geometry.point_to_polyline_distance is geometry.point_to_polyline_distance


def test_metrics_to_global_on_shard_frames_equals_the_former_copy(tmp_path: Path) -> None:
    """On the frames of written shard samples (origin, rotation as the converters store
    them), metrics.to_global_trajectories (now geometry.to_global_batch) gives what the
    former metrics copy gave, bit for bit, and maps each sample's own future back onto
    schema.to_global's global points."""
    from shard_fixtures import write_shard_folder

    from trajbench.eval import metrics

    root = write_shard_folder(tmp_path / "shards", {"mini_val": 16}, with_maps=False)
    samples = list(schema.iter_samples(schema.read_split(root, "mini_val")))
    origin = np.array([[s["origin_x"], s["origin_y"]] for s in samples])
    rotation = np.array([s["rotation"] for s in samples])
    assert np.ptp(rotation) > 0.1  # the samples have their own, distinct frames
    future = np.stack([s["target_future"] for s in samples]).astype(np.float64)
    rng = np.random.default_rng(5)
    local = future[:, None] + rng.normal(scale=2.0, size=(len(samples), 6, future.shape[1], 2))
    out = metrics.to_global_trajectories(local, origin, rotation)
    np.testing.assert_array_equal(out, _to_global_trajectories_metrics(local, origin, rotation))
    for i, sample in enumerate(samples):
        np.testing.assert_allclose(
            metrics.to_global_trajectories(
                future[i][None, None], origin[i][None], rotation[i : i + 1]
            )[0, 0],
            schema.to_global(sample["target_future"], origin[i], sample["rotation"]),
            atol=1e-9,
        )
