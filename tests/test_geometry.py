"""trajbench.core.geometry against hand-computed cases: angle wrapping, frames and their
inverse, polyline lengths, point-to-polyline distances and projections."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from trajbench import schema
from trajbench.core import geometry


def test_wrap_angle_lands_in_the_half_open_interval() -> None:
    got = geometry.wrap_angle(np.array([0.0, np.pi, -np.pi, 3 * np.pi, 7.0, -7.0, 2 * np.pi]))
    want = [0.0, -np.pi, -np.pi, -np.pi, 7.0 - 2 * np.pi, -7.0 + 2 * np.pi, 0.0]
    np.testing.assert_allclose(got, want, atol=1e-12)
    angles = np.random.default_rng(0).uniform(-50, 50, 500)
    wrapped = geometry.wrap_angle(angles)
    assert np.all((wrapped >= -np.pi) & (wrapped < np.pi))
    np.testing.assert_allclose(np.cos(wrapped), np.cos(angles), atol=1e-9)


def test_a_quarter_turn_frame_by_hand() -> None:
    # a frame at (10, 5) turned by +90 degrees: the global point (10, 7), 2 m "north" of
    # the origin, is R(pi/2) @ (0, 2) = (-2, 0) in the local frame
    local = geometry.to_local(np.array([[10.0, 7.0]]), (10.0, 5.0), math.pi / 2)
    np.testing.assert_allclose(local, [[-2.0, 0.0]], atol=1e-12)
    back = geometry.to_global(local, (10.0, 5.0), math.pi / 2)
    np.testing.assert_allclose(back, [[10.0, 7.0]], atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_batched_to_global_is_each_samples_inverse_of_to_local(seed: int) -> None:
    rng = np.random.default_rng(200 + seed)
    b, k, f = 4, 3, 12
    local = rng.normal(scale=10, size=(b, k, f, 2))
    origin = rng.normal(scale=500, size=(b, 2))
    rotation = rng.uniform(-np.pi, np.pi, size=b)
    batched = geometry.to_global_batch(local, origin, rotation)
    for i in range(b):
        np.testing.assert_allclose(
            batched[i], geometry.to_global(local[i], origin[i], rotation[i]), atol=1e-9
        )
        np.testing.assert_allclose(
            geometry.to_local(batched[i], origin[i], rotation[i]), local[i], atol=1e-9
        )
    # other ranks: one point per sample [B, 2] and paths [B, F, 2]
    np.testing.assert_allclose(
        geometry.to_global_batch(local[:, 0, 0], origin, rotation), batched[:, 0, 0]
    )
    np.testing.assert_allclose(
        geometry.to_global_batch(local[:, 0], origin, rotation), batched[:, 0]
    )


def test_polyline_length_by_hand() -> None:
    assert geometry.polyline_length(np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 5.0]])) == 6.0
    assert geometry.polyline_length(np.array([[1.0, 1.0]])) == 0.0
    assert geometry.polyline_length(np.zeros((0, 2))) == 0.0


def test_point_to_polyline_distance_by_hand() -> None:
    # an L-shaped polyline (0,0) -> (4,0) -> (4,4), a one-point one at (10, 10), an empty one
    lines = np.zeros((3, 3, 2))
    lines[0] = [[0, 0], [4, 0], [4, 4]]
    lines[1, 0] = [10, 10]
    mask = np.array([[True, True, True], [True, False, False], [False, False, False]])
    queries = np.array([[2.0, -3.0], [6.0, 2.0], [-3.0, -4.0], [10.0, 13.0]])
    got = geometry.point_to_polyline_distance(queries, lines, mask)
    # (2,-3): 3 below the first piece; (6,2): 2 right of the second; (-3,-4): 5 from (0,0)
    np.testing.assert_allclose(got[:, 0], [3.0, 2.0, 5.0, math.hypot(6.0, 9.0)])
    np.testing.assert_allclose(
        got[:, 1], [math.hypot(8, 13), math.hypot(4, 8), math.hypot(13, 14), 3.0]
    )
    assert np.all(np.isinf(got[:, 2]))


def test_project_point_to_polylines_by_hand() -> None:
    lines = [np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]]), np.array([[0.0, 5.0], [0.0, 9.0]])]
    distance, piece, direction, foot = geometry.project_point_to_polylines(
        np.array([5.0, 3.0]), lines
    )
    np.testing.assert_allclose(distance, [1.0, math.hypot(5.0, 2.0)])
    assert piece.tolist() == [1, 0]
    np.testing.assert_allclose(direction, [math.pi / 2, math.pi / 2])
    np.testing.assert_allclose(foot, [[4.0, 3.0], [0.0, 5.0]])


def test_to_global_on_shard_frames_maps_the_future_back(tmp_path: Path) -> None:
    """On the frames of written shard samples (origin, rotation as the converters store
    them), the metrics' batched transform maps each sample's own future onto
    ``schema.to_global``'s global points."""
    from shard_fixtures import write_shard_folder

    from trajbench.eval import metrics

    root = write_shard_folder(tmp_path / "shards", {"mini_val": 16}, with_maps=False)
    samples = list(schema.iter_samples(schema.read_split(root, "mini_val")))
    origin = np.array([[s["origin_x"], s["origin_y"]] for s in samples])
    rotation = np.array([s["rotation"] for s in samples])
    assert np.ptp(rotation) > 0.1  # the samples have their own, distinct frames
    future = np.stack([s["target_future"] for s in samples]).astype(np.float64)
    out = metrics.to_global_trajectories(future[:, None], origin, rotation)
    for i, sample in enumerate(samples):
        np.testing.assert_allclose(
            out[i, 0],
            schema.to_global(sample["target_future"], origin[i], sample["rotation"]),
            atol=1e-9,
        )
