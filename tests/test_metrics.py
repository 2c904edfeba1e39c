"""Metrics: hand-computed cases, conventions, and number-for-number parity with the devkit."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import torch

from trajbench.eval import metrics

# --------------------------------------------------------------------------- fixtures


def random_case(seed: int, b: int, k: int, f: int = 12, spread: float = 2.0):
    """Ground truth random walks, predictions scattered around them, distinct probabilities."""
    rng = np.random.default_rng(seed)
    future = np.cumsum(rng.normal(0.0, 1.5, size=(b, f, 2)), axis=1)
    noise = np.cumsum(rng.normal(0.0, spread / np.sqrt(f), size=(b, k, f, 2)), axis=2)
    trajectories = future[:, None] + noise
    logits = rng.normal(size=(b, k))
    probabilities = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    return trajectories, probabilities, future


def threshold_case(b: int = 64, k: int = 5, f: int = 12, seed: int = 7):
    """Modes whose error is exactly 2 m, or 2 m +- 1e-9, at one step (the MR edge)."""
    rng = np.random.default_rng(seed)
    # dyadic coordinates keep (gt + offset) - gt exact in binary floating point
    future = rng.integers(-64, 64, size=(b, f, 2)) * 0.25
    trajectories = np.repeat(future[:, None], k, axis=1).astype(np.float64)
    choices = np.array([2.0, 2.0 - 1e-9, 2.0 + 1e-9, 1.5, 2.5])
    for i in range(b):
        for j in range(k):
            step = rng.integers(0, f)
            angle = rng.choice([0.0, np.pi / 2, np.pi, 3 * np.pi / 2])
            radius = rng.choice(choices)
            offset = radius * np.array([np.cos(angle), np.sin(angle)]).round(12)
            trajectories[i, j, step] += offset
            trajectories[i, j, :step] += 0.5 * rng.random((step, 2))  # smaller errors before
    probabilities = rng.permutation(np.arange(1, k + 1, dtype=np.float64))
    probabilities = np.tile(probabilities / probabilities.sum(), (b, 1))
    for i in range(b):
        probabilities[i] = rng.permutation(probabilities[i])
    return trajectories, probabilities, future


# --------------------------------------------------------------------------- hand-computed


def test_hand_computed_two_modes():
    future = np.array([[[0.0, 1.0], [0.0, 2.0]]])  # [1, 2, 2]
    trajectories = np.array(
        [
            [
                [[0.0, 1.0], [3.0, 2.0]],  # errors 0, 3: ADE 1.5, FDE 3, max 3
                [[1.0, 1.0], [1.0, 2.0]],  # errors 1, 1: ADE 1, FDE 1, max 1
            ]
        ]
    )
    probabilities = np.array([[0.7, 0.3]])
    np.testing.assert_allclose(metrics.min_ade(trajectories, probabilities, future, 1), [1.5])
    np.testing.assert_allclose(metrics.min_ade(trajectories, probabilities, future, 2), [1.0])
    np.testing.assert_allclose(metrics.min_fde(trajectories, probabilities, future, 1), [3.0])
    np.testing.assert_allclose(metrics.min_fde(trajectories, probabilities, future, 2), [1.0])
    np.testing.assert_array_equal(
        metrics.miss_rate_nuscenes(trajectories, probabilities, future, 1), [1.0]
    )
    np.testing.assert_array_equal(
        metrics.miss_rate_nuscenes(trajectories, probabilities, future, 2), [0.0]
    )
    np.testing.assert_array_equal(
        metrics.miss_rate_endpoint(trajectories, probabilities, future, 1), [1.0]
    )
    # k=1: best = mode 0, p~ = 1 -> brier term 0; k=2: best = mode 1, p = 0.3
    np.testing.assert_allclose(metrics.brier_min_fde(trajectories, probabilities, future, 1), [3.0])
    np.testing.assert_allclose(
        metrics.brier_min_fde(trajectories, probabilities, future, 2), [1.0 + 0.7**2]
    )
    result = metrics.compute_metrics(trajectories, probabilities, future, ks=(1, 2))
    assert result == pytest.approx(
        {
            "minADE_1": 1.5,
            "minFDE_1": 3.0,
            "MR_endpoint_1": 1.0,
            "MR_nuscenes_1": 1.0,
            "brier_minFDE_1": 3.0,
            "minADE_2": 1.0,
            "minFDE_2": 1.0,
            "MR_endpoint_2": 0.0,
            "MR_nuscenes_2": 0.0,
            "brier_minFDE_2": 1.49,
        }
    )


def test_ranking_uses_probability_not_index():
    future = np.zeros((1, 1, 2))
    trajectories = np.array([[[[5.0, 0.0]], [[1.0, 0.0]], [[3.0, 0.0]]]])
    probabilities = np.array([[0.1, 0.2, 0.7]])  # rank: 2, 1, 0
    np.testing.assert_allclose(metrics.min_fde(trajectories, probabilities, future, 1), [3.0])
    np.testing.assert_allclose(metrics.min_fde(trajectories, probabilities, future, 2), [1.0])


def test_ties_keep_the_lower_index_first():
    future = np.zeros((1, 1, 2))
    trajectories = np.array([[[[4.0, 0.0]], [[1.0, 0.0]], [[2.0, 0.0]]]])
    probabilities = np.full((1, 3), 1.0 / 3.0)
    np.testing.assert_array_equal(metrics.rank_modes(probabilities), [[0, 1, 2]])
    np.testing.assert_allclose(metrics.min_fde(trajectories, probabilities, future, 1), [4.0])
    np.testing.assert_allclose(metrics.min_fde(trajectories, probabilities, future, 2), [1.0])


def test_miss_threshold_operators():
    """nuScenes: max error >= 2 is a miss; endpoint: FDE > 2 is a miss."""
    future = np.zeros((3, 2, 2))
    trajectories = np.zeros((3, 1, 2, 2))
    trajectories[0, 0, 1] = (2.0, 0.0)  # FDE = max = 2 exactly
    trajectories[1, 0, 0] = (0.0, 2.0)  # max = 2 at the first step, FDE 0
    trajectories[2, 0, 1] = (0.0, 1.999)
    probabilities = np.ones((3, 1))
    np.testing.assert_array_equal(
        metrics.miss_rate_nuscenes(trajectories, probabilities, future, 1), [1, 1, 0]
    )
    np.testing.assert_array_equal(
        metrics.miss_rate_endpoint(trajectories, probabilities, future, 1), [0, 0, 0]
    )


def test_brier_renormalises_over_top_k():
    future = np.zeros((1, 1, 2))
    trajectories = np.array([[[[3.0, 0.0]], [[1.0, 0.0]], [[0.0, 0.0]]]])
    probabilities = np.array([[0.5, 0.3, 0.2]])
    # top-2 = modes 0, 1; best = mode 1 (FDE 1); p~ = 0.3 / 0.8
    expected = 1.0 + (1.0 - 0.3 / 0.8) ** 2
    np.testing.assert_allclose(
        metrics.brier_min_fde(trajectories, probabilities, future, 2), [expected]
    )
    # top-3: best = mode 2 (FDE 0), p~ = 0.2
    np.testing.assert_allclose(
        metrics.brier_min_fde(trajectories, probabilities, future, 3), [0.8**2]
    )


def test_brier_fde_tie_goes_to_the_more_probable_mode():
    future = np.zeros((1, 1, 2))
    trajectories = np.array([[[[1.0, 0.0]], [[0.0, 1.0]]]])  # both FDE 1
    probabilities = np.array([[0.25, 0.75]])
    np.testing.assert_allclose(
        metrics.brier_min_fde(trajectories, probabilities, future, 2), [1.0 + 0.25**2]
    )


def test_future_mask_excludes_steps_and_fde_uses_last_valid_step():
    trajectories, probabilities, future = random_case(3, b=8, k=4)
    mask = np.ones((8, 12), dtype=bool)
    mask[:, 9:] = False
    garbage_traj = trajectories.copy()
    garbage_traj[:, :, 9:] += 1000.0
    masked = metrics.compute_per_sample_metrics(
        garbage_traj, probabilities, future, mask, ks=(1, 3)
    )
    truncated = metrics.compute_per_sample_metrics(
        trajectories[:, :, :9], probabilities, future[:, :9], None, ks=(1, 3)
    )
    for name, values in truncated.items():
        np.testing.assert_allclose(masked[name], values, rtol=0, atol=1e-12, err_msg=name)


def test_interior_mask_gap():
    future = np.zeros((1, 3, 2))
    trajectories = np.array([[[[1.0, 0.0], [100.0, 0.0], [3.0, 0.0]]]])
    mask = np.array([[True, False, True]])
    probabilities = np.ones((1, 1))
    np.testing.assert_allclose(metrics.min_ade(trajectories, probabilities, future, 1, mask), [2.0])
    np.testing.assert_allclose(metrics.min_fde(trajectories, probabilities, future, 1, mask), [3.0])
    np.testing.assert_array_equal(
        metrics.miss_rate_nuscenes(trajectories, probabilities, future, 1, future_mask=mask), [1.0]
    )


def test_errors_are_loud():
    trajectories, probabilities, future = random_case(0, b=2, k=3)
    with pytest.raises(ValueError, match="k must be"):
        metrics.min_ade(trajectories, probabilities, future, 4)
    with pytest.raises(ValueError, match="no valid future step"):
        metrics.min_ade(trajectories, probabilities, future, 1, np.zeros((2, 12), bool))
    with pytest.raises(ValueError, match="probabilities must be"):
        metrics.min_ade(trajectories, probabilities[:, :2], future, 1)
    bad = trajectories.copy()
    bad[0, 0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        metrics.min_fde(bad, probabilities, future, 1)


def test_endpoint_miss_rate_never_exceeds_nuscenes_miss_rate():
    for seed, k in [(1, 1), (2, 5), (3, 10)]:
        trajectories, probabilities, future = random_case(seed, b=300, k=k, spread=3.0)
        for top in sorted({1, min(5, k), k}):
            endpoint = metrics.miss_rate_endpoint(trajectories, probabilities, future, top)
            nuscenes = metrics.miss_rate_nuscenes(trajectories, probabilities, future, top)
            assert np.all(endpoint <= nuscenes)
            assert nuscenes.mean() > endpoint.mean()  # the pointwise maximum is stricter


def test_torch_inputs_match_numpy():
    trajectories, probabilities, future = random_case(5, b=16, k=5)
    mask = np.ones((16, 12), bool)
    from_numpy = metrics.compute_metrics(trajectories, probabilities, future, mask, ks=(1, 5))
    from_torch = metrics.compute_metrics(
        torch.from_numpy(trajectories).float().requires_grad_(),
        torch.from_numpy(probabilities).float(),
        torch.from_numpy(future).float(),
        torch.from_numpy(mask),
        ks=(1, 5),
    )
    assert set(from_torch) == {f"{m}_{k}" for m in metrics.METRIC_NAMES for k in (1, 5)}
    for name, value in from_numpy.items():
        assert from_torch[name] == pytest.approx(value, abs=1e-5)


# --------------------------------------------------------------------------- off-road


def test_offroad_rate_hand_made_polygon():
    road = shapely.box(0.0, -2.0, 100.0, 2.0)
    t = np.linspace(1.0, 12.0, 12)
    inside = np.stack([5 * t, np.zeros_like(t)], axis=-1)
    leaves = np.stack([5 * t, 0.5 * t], axis=-1)  # y reaches 6 m
    # both end points inside, the straight line between them crosses a notch
    notched = shapely.difference(road, shapely.box(31.0, -3.0, 33.0, 3.0))
    trajectories = np.stack([np.stack([inside, leaves]), np.stack([inside, inside])])
    np.testing.assert_allclose(metrics.offroad_rate(trajectories, road), [0.5, 0.0])
    gap = np.stack([np.stack([5 * t, np.zeros_like(t)], axis=-1)])[None]  # crosses x in [31, 33]
    assert metrics.offroad_rate(gap, notched, points_per_step=1)[0] == 0.0  # points skip the notch
    assert metrics.offroad_rate(gap, notched, points_per_step=10)[0] == 1.0
    by_location = {"a": road, "b": shapely.box(1000.0, 1000.0, 1001.0, 1001.0)}
    np.testing.assert_allclose(
        metrics.offroad_rate(trajectories, by_location, ["a", "b"]), [0.5, 1.0]
    )
    with pytest.raises(ValueError, match="no drivable area"):
        metrics.offroad_rate(trajectories, by_location, ["a", "c"])


def test_to_global_inverts_the_agent_frame():
    from trajbench import schema

    rng = np.random.default_rng(0)
    local = rng.normal(size=(3, 2, 4, 2))
    origin = rng.normal(size=(3, 2)) * 100
    rotation = rng.uniform(-np.pi, np.pi, size=3)
    out = metrics.to_global_trajectories(local, origin, rotation)
    for i in range(3):
        np.testing.assert_allclose(
            out[i], schema.to_global(local[i], origin[i], rotation[i]), atol=1e-9
        )


# --------------------------------------------------------------------------- devkit parity


def _devkit_per_sample(devkit_metric, trajectories, probabilities, future):
    from nuscenes.eval.prediction.data_classes import Prediction

    rows = []
    for i in range(len(future)):
        prediction = Prediction("instance", "sample", trajectories[i], probabilities[i])
        rows.append(devkit_metric(future[i], prediction))
    return np.concatenate(rows, axis=0)  # [B, len(k_to_report)]


@pytest.mark.parametrize(
    ("seed", "k", "ks"),
    [(11, 1, [1]), (12, 5, [1, 2, 5]), (13, 10, [1, 5, 10]), (14, 25, [1, 5, 10, 25])],
)
def test_devkit_parity_random(seed, k, ks):
    pytest.importorskip("nuscenes")
    from nuscenes.eval.prediction.metrics import MinADEK, MinFDEK, MissRateTopK, RowMean

    trajectories, probabilities, future = random_case(seed, b=150, k=k, spread=2.5)
    assert all(len(np.unique(row)) == k for row in probabilities)  # tie-free
    _check_parity(trajectories, probabilities, future, ks, MinADEK, MinFDEK, MissRateTopK, RowMean)


def test_devkit_parity_at_the_miss_threshold():
    pytest.importorskip("nuscenes")
    from nuscenes.eval.prediction.metrics import MinADEK, MinFDEK, MissRateTopK, RowMean

    trajectories, probabilities, future = threshold_case()
    exact = np.isclose(metrics.max_error_per_mode(trajectories, future), 2.0, rtol=0, atol=1e-8)
    assert exact.any()
    _check_parity(
        trajectories, probabilities, future, [1, 2, 5], MinADEK, MinFDEK, MissRateTopK, RowMean
    )


def _check_parity(trajectories, probabilities, future, ks, MinADEK, MinFDEK, MissRateTopK, RowMean):
    ours = metrics.compute_per_sample_metrics(trajectories, probabilities, future, ks=ks)
    means = metrics.compute_metrics(trajectories, probabilities, future, ks=ks)
    pairs = [
        (MinADEK(ks, [RowMean()]), "minADE"),
        (MinFDEK(ks, [RowMean()]), "minFDE"),
        (MissRateTopK(ks, [RowMean()], tolerance=2.0), "MR_nuscenes"),
    ]
    for devkit_metric, name in pairs:
        theirs = _devkit_per_sample(devkit_metric, trajectories, probabilities, future)
        aggregated = RowMean()(theirs)
        for column, k in enumerate(ks):
            np.testing.assert_allclose(
                ours[f"{name}_{k}"],
                theirs[:, column],
                rtol=1e-12,
                atol=1e-12,
                err_msg=f"{name}_{k}",
            )
            assert means[f"{name}_{k}"] == pytest.approx(aggregated[column], rel=1e-12, abs=1e-12)


def test_devkit_offroad_parity():
    """The devkit's raster-and-spline OffRoadRate against ours, on paths clear of the edge."""
    pytest.importorskip("nuscenes")
    from nuscenes.eval.prediction.data_classes import Prediction
    from nuscenes.eval.prediction.metrics import OffRoadRate, RowMean

    # a T-shaped road network in a 120 m x 120 m map, plus a roundabout island hole
    road = shapely.union_all(
        [
            shapely.box(10, 50, 110, 62),
            shapely.box(54, 5, 66, 115),
            shapely.Point(60, 56).buffer(20),
        ]
    )
    road = shapely.difference(road, shapely.Point(60, 56).buffer(6))
    pixels = 10
    cols, rows = np.meshgrid(np.arange(120 * pixels), np.arange(120 * pixels))
    mask = shapely.contains_xy(road, (cols + 0.5) / pixels, (rows + 0.5) / pixels)

    class Helper:
        def get_map_name_from_sample_token(self, sample_token: str) -> str:
            return "test-map"

    devkit = OffRoadRate.__new__(OffRoadRate)  # skip loading real maps from a dataroot
    devkit._aggregators = [RowMean()]
    devkit.helper = Helper()
    devkit.drivable_area_polygons = {"test-map": mask}
    devkit.pixels_per_meter = pixels
    devkit.number_of_points = 200

    rng = np.random.default_rng(21)
    samples, count = [], 0
    boundary = road.boundary
    while len(samples) < 60 and count < 5000:
        count += 1
        start = rng.uniform(15, 105, size=2)
        if not road.contains(shapely.Point(start)):
            continue
        axis = rng.integers(0, 2)
        velocity = np.zeros(2)
        velocity[axis] = rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 4.0)
        bend = rng.normal(0, 0.1, size=2)
        t = np.arange(1, 13)[:, None] * 0.5
        modes = []
        for _ in range(3):
            v = velocity + rng.normal(0, 0.8, size=2)
            modes.append(start + v * t + bend * t**2)
        modes = np.stack(modes)  # [3, 12, 2]
        dense = metrics._densify(modes, 40)
        d = shapely.distance(boundary, shapely.points(dense.reshape(-1, 2))).reshape(3, -1)
        inside = shapely.contains_xy(road, dense[..., 0], dense[..., 1])
        clear = all(
            (inside[m].all() and d[m].min() > 0.5) or (~inside[m] & (d[m] > 0.5)).any()
            for m in range(3)
        )
        if clear and dense.min() > 1 and dense.max() < 119:
            samples.append(modes)
    trajectories = np.stack(samples)
    ours = metrics.offroad_rate(trajectories, road)
    theirs = np.array(
        [devkit(None, Prediction("i", "s", modes, np.ones(3) / 3))[0] for modes in trajectories]
    )
    assert 0.1 < ours.mean() < 0.9  # both on-road and off-road modes are exercised
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-12)
