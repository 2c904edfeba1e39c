"""Baselines on hand-made batches: exact cases, the devkit's physics models, the registry."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trajbench import baselines, schema
from trajbench.baselines import lane_following, physics
from trajbench.baselines.learned import build_learned_baseline
from trajbench.core.errors import ConfigError
from trajbench.data import Batch, collate
from trajbench.eval import metrics
from trajbench.interface import Prediction, Predictor

DT = 0.5
H, F, P = schema.HISTORY_STEPS, schema.FUTURE_STEPS, 10


def split_lane(points: np.ndarray, size: int = P) -> list[np.ndarray]:
    """Consecutive pieces of ``size`` points sharing their joint point (as the converter does)."""
    pieces, start = [], 0
    while start < len(points) - 1:
        pieces.append(points[start : start + size])
        start += size - 1
    return pieces


def make_sample(
    history: np.ndarray,
    future: np.ndarray,
    history_mask: np.ndarray | None = None,
    lanes: list[np.ndarray] | None = None,
    sample_id: str = "s",
) -> dict:
    """A reshaped sample (see ``schema.reshape_row``) with the given target track and lanes."""
    segments = [piece for lane in (lanes or []) for piece in split_lane(lane)]
    lane_points = np.zeros((len(segments), P, 2), np.float32)
    lane_mask = np.zeros((len(segments), P), bool)
    for i, piece in enumerate(segments):
        lane_points[i, : len(piece)] = piece
        lane_mask[i, : len(piece)] = True
    mask = np.ones(H, bool) if history_mask is None else np.asarray(history_mask, bool)
    return {
        "sample_id": sample_id,
        "location": "test",
        "origin_x": 0.0,
        "origin_y": 0.0,
        "rotation": 0.0,
        "origin_yaw": np.pi / 2,  # heading along +y in this (already local) frame
        "target_history": np.where(mask[:, None], history, 0.0).astype(np.float32),
        "target_history_mask": mask,
        "target_future": np.asarray(future, np.float32),
        "target_future_mask": np.ones(F, bool),
        "target_type": 0,
        "neighbor_count": 0,
        "neighbor_type": np.zeros(0, np.int8),
        "neighbor_history": np.zeros((0, H, 2), np.float32),
        "neighbor_history_mask": np.zeros((0, H), bool),
        "lane_count": len(segments),
        "lane_points": lane_points,
        "lane_point_mask": lane_mask,
        "lane_is_connector": np.zeros(len(segments), bool),
        "lane_has_predecessor": np.zeros(len(segments), bool),
        "lane_predecessor": np.full(len(segments), -1, np.int32),
        "lane_label": np.full(F, -1, np.int32),
    }


def batch_of(samples: list[dict]) -> Batch:
    return collate(samples, lane_segment_points=P)


def straight_track(speed: float, angle: float) -> tuple[np.ndarray, np.ndarray]:
    direction = np.array([np.cos(angle), np.sin(angle)])
    history = np.arange(-(H - 1), 1)[:, None] * speed * DT * direction
    future = np.arange(1, F + 1)[:, None] * speed * DT * direction
    return history, future


def circle_track(speed: float, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Counter-clockwise circle through (0, 0) with heading +y there, sampled at 2 Hz."""
    omega = speed / radius
    tau = np.arange(-(H - 1), F + 1) * DT * omega
    points = np.stack([-radius + radius * np.cos(tau), radius * np.sin(tau)], axis=1)
    return points[:H], points[H:]


def along(polyline: np.ndarray, arc: np.ndarray) -> np.ndarray:
    length = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(polyline, axis=0), axis=1))])
    return np.stack(
        [np.interp(arc, length, polyline[:, 0]), np.interp(arc, length, polyline[:, 1])], 1
    )


def line(start, end, step: float = 1.0) -> np.ndarray:
    start, end = np.asarray(start, float), np.asarray(end, float)
    count = int(np.ceil(np.linalg.norm(end - start) / step)) + 1
    return start + np.linspace(0.0, 1.0, count)[:, None] * (end - start)


# --------------------------------------------------------------------------- physics


def test_constant_velocity_exact_on_a_straight_track():
    history, future = straight_track(speed=7.0, angle=np.deg2rad(30))
    batch = batch_of([make_sample(history, future)])
    prediction = physics.ConstantVelocity().predict(batch, num_modes=3)
    assert prediction.trajectories.shape == (1, 3, F, 2)
    for mode in range(3):
        np.testing.assert_allclose(prediction.trajectories[0, mode].numpy(), future, atol=1e-4)


def test_constant_velocity_heading_uses_the_frame_heading():
    history, future = straight_track(speed=6.0, angle=np.pi / 2)  # along +y = the heading
    batch = batch_of([make_sample(history, future)])
    np.testing.assert_allclose(
        physics.ConstantVelocityHeading().predict(batch, 1).trajectories[0, 0].numpy(),
        future,
        atol=1e-4,
    )
    # moving at 30 degrees: same speed, but along +y (the devkit's box heading)
    history, _ = straight_track(speed=6.0, angle=np.deg2rad(30))
    batch = batch_of([make_sample(history, future)])
    path = physics.ConstantVelocityHeading().predict(batch, 1).trajectories[0, 0].numpy()
    np.testing.assert_allclose(path[:, 0], 0.0, atol=1e-6)
    np.testing.assert_allclose(path[:, 1], 6.0 * DT * np.arange(1, F + 1), atol=1e-4)


def test_heading_models_follow_the_heading_in_the_translate_frame():
    # translate frame: no rotation, the heading is the global yaw (30 degrees here)
    yaw = np.deg2rad(30)
    history, future = straight_track(speed=6.0, angle=yaw)
    sample = make_sample(history, future)
    sample["origin_yaw"], sample["rotation"] = yaw, 0.0
    batch = batch_of([sample])
    np.testing.assert_allclose(batch.heading.numpy(), [yaw])
    for model in (physics.ConstantVelocityHeading(), physics.PhysicsOracle()):
        path = model.predict(batch, 1).trajectories[0, 0].numpy()
        np.testing.assert_allclose(path, future, atol=1e-4)


def test_one_history_point_means_zero_velocity():
    history, future = straight_track(speed=9.0, angle=0.3)
    mask = np.zeros(H, bool)
    mask[-1] = True
    batch = batch_of([make_sample(history, future, history_mask=mask)])
    kin = physics.batch_kinematics(batch)
    assert kin.speed[0] == 0 and kin.acceleration[0] == 0 and kin.yaw_rate[0] == 0
    for predictor in (
        physics.ConstantVelocity(),
        physics.ConstantVelocityHeading(),
        physics.PhysicsOracle(),
    ):
        np.testing.assert_array_equal(predictor.predict(batch, 2).trajectories.numpy(), 0.0)


def test_history_kinematics_match_the_devkit_definitions():
    # speeds 2 m/s then 3 m/s over the last two 0.5 s steps; chords at 90 and 90 + 10 degrees
    p2 = np.array([0.0, -2.5])
    p1 = p2 + 1.0 * np.array([np.cos(np.deg2rad(80)), np.sin(np.deg2rad(80))])
    p0 = p1 + 1.5 * np.array([np.cos(np.deg2rad(90)), np.sin(np.deg2rad(90))])
    history = np.stack([p2 - 5, p2 - 5, p2, p1, p0]) - p0
    mask = np.array([False, False, True, True, True])
    kin = physics.history_kinematics(history[None], mask[None])
    assert kin.speed[0] == pytest.approx(3.0)
    assert kin.acceleration[0] == pytest.approx((3.0 - 2.0) / DT)
    assert kin.yaw_rate[0] == pytest.approx(np.deg2rad(10) / DT)
    np.testing.assert_allclose(kin.velocity[0], [0.0, 3.0], atol=1e-12)
    # a gap: only the consecutive run that ends at the current point counts
    gap = np.array([True, True, False, True, True])
    kin = physics.history_kinematics(history[None], gap[None])
    assert kin.acceleration[0] == 0 and kin.yaw_rate[0] == 0 and kin.speed[0] == pytest.approx(3.0)


def test_rollouts_match_the_devkit_physics_models():
    pytest.importorskip("nuscenes")
    from nuscenes.prediction.models import physics as devkit

    rng = np.random.default_rng(4)
    for _ in range(20):
        kin = physics.Kinematics(
            position=np.zeros((1, 2)),
            velocity=np.zeros((1, 2)),
            speed=rng.uniform(0, 15, 1),
            acceleration=rng.normal(0, 2, 1),
            yaw_rate=rng.normal(0, 0.4, 1),
            heading=np.full(1, np.pi / 2),
        )
        v, a, w, yaw = kin.speed[0], kin.acceleration[0], kin.yaw_rate[0], kin.heading[0]
        state = (
            0.0,
            0.0,
            v * np.cos(yaw),
            v * np.sin(yaw),
            a * np.cos(yaw),
            a * np.sin(yaw),
            v,
            w,
            a,
            yaw,
        )
        expected = {
            "constant_acceleration_and_heading": devkit._constant_acceleration_and_heading(
                state, 6, 2
            ),
            "constant_magnitude_accel_and_yaw_rate": devkit._constant_magnitude_accel_and_yaw_rate(
                state, 6, 2
            ),
            "constant_speed_and_yaw_rate": devkit._constant_speed_and_yaw_rate(state, 6, 2),
            "constant_velocity_and_heading": devkit._constant_velocity_heading_from_kinematics(
                state, 6, 2
            ),
        }
        ours = physics.physics_rollouts(kin, F, heading_update="start")[0]
        for index, name in enumerate(physics.PHYSICS_MODELS):
            np.testing.assert_allclose(ours[index], expected[name], rtol=0, atol=1e-9, err_msg=name)


def test_turning_models_on_a_circle():
    speed, radius = 8.0, 25.0
    history, future = circle_track(speed, radius)
    batch = batch_of([make_sample(history, future)])
    kin = physics.batch_kinematics(batch)
    omega = speed / radius
    assert kin.yaw_rate[0] == pytest.approx(omega, rel=1e-5)
    chord = 2 * radius * np.sin(omega * DT / 2)
    assert kin.speed[0] == pytest.approx(chord / DT, rel=1e-5)
    assert abs(kin.acceleration[0]) < 1e-3
    # the midpoint heading rule reproduces the circle exactly
    midpoint = physics.constant_speed_and_yaw_rate(kin, F, heading_update="midpoint")[0]
    np.testing.assert_allclose(midpoint, future, atol=1e-3)
    # the devkit's rule steps along the start-of-step heading: the circle turned by -w dt / 2
    start = physics.constant_speed_and_yaw_rate(kin, F, heading_update="start")[0]
    turn = -omega * DT / 2
    rotation = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    np.testing.assert_allclose(start, future @ rotation.T, atol=1e-3)
    # constant magnitude of acceleration with a = 0 equals constant speed and yaw rate
    np.testing.assert_allclose(
        physics.constant_magnitude_accel_and_yaw_rate(kin, F, heading_update="midpoint")[0],
        midpoint,
        atol=1e-3,
    )
    # constant velocity and heading goes straight along the tangent (+y) at the chord speed
    straight = physics.constant_velocity_and_heading(kin, F)[0]
    np.testing.assert_allclose(straight[:, 0], 0.0, atol=1e-9)
    np.testing.assert_allclose(straight[:, 1], chord * np.arange(1, F + 1), rtol=1e-5)
    # the oracle (midpoint rule) finds the exact circle; the devkit-rule oracle beats going straight
    exact = (
        physics.PhysicsOracle(heading_update="midpoint")
        .predict(batch, 1)
        .trajectories[0, 0]
        .numpy()
    )
    np.testing.assert_allclose(exact, future, atol=1e-3)
    _, choice = physics.PhysicsOracle().select(batch)
    assert physics.PHYSICS_MODELS[choice[0]] in (
        "constant_speed_and_yaw_rate",
        "constant_magnitude_accel_and_yaw_rate",
    )


def random_tracks(seed: int, count: int) -> Batch:
    rng = np.random.default_rng(seed)
    samples = []
    for i in range(count):
        speed, radius = rng.uniform(0, 15), rng.uniform(8, 200) * rng.choice([-1, 1])
        history, future = circle_track(speed, radius)
        future = future + np.cumsum(rng.normal(0, 0.4, (F, 2)), axis=0)  # the truth wanders off
        history = history + rng.normal(0, 0.05, (H, 2)) * (np.arange(H) < H - 1)[:, None]
        mask = np.arange(H) >= rng.integers(0, H)  # some short histories
        samples.append(make_sample(history, future, history_mask=mask, sample_id=str(i)))
    return batch_of(samples)


@pytest.mark.parametrize("heading_update", physics.HEADING_UPDATES)
def test_physics_oracle_never_worse_than_its_members(heading_update):
    batch = random_tracks(seed=8, count=120)
    kin = physics.batch_kinematics(batch)
    members = physics.physics_rollouts(kin, F, heading_update=heading_update)  # [B, 4, F, 2]
    future = batch.future.numpy().astype(np.float64)
    member_ade = metrics.ade_per_mode(members, future)  # [B, 4]
    member_rss = np.sqrt((np.linalg.norm(members - future[:, None], axis=-1) ** 2).sum(-1))

    ade_oracle = physics.PhysicsOracle(criterion="ade", heading_update=heading_update).predict(
        batch, 5
    )
    ones = np.ones((batch.size, 5)) / 5
    oracle_ade = metrics.min_ade(ade_oracle.trajectories.numpy(), ones, future, 5)
    assert np.all(oracle_ade <= member_ade.min(axis=1) + 1e-5)
    assert np.mean(oracle_ade) < np.mean(member_ade, axis=0).min()  # a real choice is made

    devkit_oracle = physics.PhysicsOracle(heading_update=heading_update)  # the devkit's criterion
    _, choice = devkit_oracle.select(batch)
    np.testing.assert_array_equal(choice, np.argmin(member_rss, axis=1))
    path = devkit_oracle.predict(batch, 1).trajectories.numpy()[:, 0]
    rss = np.sqrt((np.linalg.norm(path - future, axis=-1) ** 2).sum(-1))
    assert np.all(rss <= member_rss.min(axis=1) + 1e-4)
    assert "uses ground truth" in devkit_oracle.name


# --------------------------------------------------------------------------- lane following


def curved_lane() -> np.ndarray:
    """Straight up the y axis to (0, 0), then a left arc of radius 30 m for 90 degrees."""
    straight = line((0.0, -20.0), (0.0, 0.0))
    theta = np.linspace(0.0, np.pi / 2, int(np.ceil(30 * np.pi / 2)) + 1)[1:]
    arc = np.stack([-30 + 30 * np.cos(theta), 30 * np.sin(theta)], axis=1)
    tail = line(arc[-1], arc[-1] + (-40.0, 0.0))[1:]
    return np.concatenate([straight, arc, tail])


def test_lane_following_exact_when_the_truth_follows_the_lane():
    speed = 9.0
    lane = curved_lane()
    history = np.arange(-(H - 1), 1)[:, None] * speed * DT * np.array([0.0, 1.0])
    ahead = lane[lane[:, 1] >= 0]  # from the origin on
    future = along(ahead, speed * DT * np.arange(1, F + 1))
    opposite = line((-3.5, 40.0), (-3.5, -20.0))  # oncoming lane: wrong direction, ignored
    batch = batch_of([make_sample(history, future, lanes=[lane, opposite])])
    predictor = lane_following.LaneFollowing()
    prediction = predictor.predict(batch, num_modes=3)
    np.testing.assert_allclose(prediction.trajectories[0, 0].numpy(), future, atol=1e-4)
    assert prediction.probabilities[0, 0] == prediction.probabilities[0].max()
    assert predictor.lane_mode_counts(batch, 3)[0] == 1  # one lane path; the rest are CV
    cv = physics.ConstantVelocity().predict(batch, 1).trajectories[0, 0]
    for mode in (1, 2):
        np.testing.assert_allclose(prediction.trajectories[0, mode], cv, atol=1e-5)


def test_lane_following_modes_follow_distinct_branches_at_a_fork():
    speed = 8.0
    approach = line((0.0, -20.0), (0.0, 10.0))
    straight_on = line((0.0, 10.0), (0.0, 70.0))
    theta = np.linspace(0.0, np.pi / 2, 25)
    right_turn = np.stack([15 - 15 * np.cos(theta), 10 + 15 * np.sin(theta)], axis=1)
    right_turn = np.concatenate(
        [right_turn, line(right_turn[-1], right_turn[-1] + (40.0, 0.0))[1:]]
    )
    history = np.arange(-(H - 1), 1)[:, None] * speed * DT * np.array([0.0, 1.0])
    arc = speed * DT * np.arange(1, F + 1)
    straight_path = np.concatenate([line((0.0, 0.0), (0.0, 10.0)), straight_on[1:]])
    turn_path = np.concatenate([line((0.0, 0.0), (0.0, 10.0)), right_turn[1:]])
    future = along(straight_path, arc)
    batch = batch_of([make_sample(history, future, lanes=[approach, straight_on, right_turn])])
    prediction = lane_following.LaneFollowing().predict(batch, num_modes=5)
    modes = prediction.trajectories[0].numpy()
    np.testing.assert_allclose(modes[0], future, atol=1e-4)  # straight on: the most probable
    np.testing.assert_allclose(modes[1], along(turn_path, arc), atol=1e-4)  # the right turn
    assert prediction.probabilities[0, 0] > prediction.probabilities[0, 1]
    assert np.linalg.norm(modes[0, -1] - modes[1, -1]) > 10
    assert lane_following.LaneFollowing().lane_mode_counts(batch, 5)[0] == 2


def test_lane_following_without_lanes_is_constant_velocity():
    history, future = straight_track(speed=5.0, angle=1.2)
    batch = batch_of(
        [make_sample(history, future), make_sample(history, future, lanes=[line((0, -5), (0, 50))])]
    )
    predictor = lane_following.LaneFollowing()
    prediction = predictor.predict(batch, num_modes=2)
    cv = physics.ConstantVelocity().predict(batch, 2).trajectories
    torch.testing.assert_close(prediction.trajectories[0], cv[0])
    np.testing.assert_array_equal(predictor.lane_mode_counts(batch, 2), [0, 1])
    np.testing.assert_allclose(prediction.probabilities[0].numpy(), [0.5, 0.5])


# --------------------------------------------------------------------------- learned


def test_learned_baseline_loss_falls_on_a_fixed_batch():
    torch.manual_seed(0)
    batch = random_tracks(seed=3, count=16)
    model = build_learned_baseline(k=3, hidden=32)
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny tensors: threads only contend with other processes
    try:
        for _ in range(40):
            loss = model.loss(batch)
            assert set(loss) == {"total", "reg", "cls"}
            optimiser.zero_grad()
            loss["total"].backward()
            optimiser.step()
            losses.append(loss["total"].item())
    finally:
        torch.set_num_threads(threads)
    assert losses[-1] < 0.6 * losses[0]
    prediction = model.predict(batch, num_modes=2)
    assert prediction.trajectories.shape == (16, 2, F, 2)
    assert model.name == "lstm encoder-decoder"
    with pytest.raises(ConfigError):
        model.predict(batch, num_modes=4)


# --------------------------------------------------------------------------- all predictors


@pytest.mark.parametrize(
    ("name", "kwargs"),
    [
        ("constant_velocity", {}),
        ("constant_velocity_heading", {}),
        ("physics_oracle", {}),
        ("lane_following", {}),
        ("lstm", {"k": 6}),
    ],
)
def test_predictors_satisfy_the_protocol(name, kwargs):
    torch.manual_seed(0)
    batch = random_tracks(seed=5, count=6)
    lanes = [line((x, -20.0), (x, 60.0)) for x in (-3.5, 0.0, 3.5)]
    batch = batch_of(
        [
            make_sample(
                batch.target_history[i].numpy(),
                batch.future[i].numpy(),
                batch.target_history_mask[i].numpy(),
                lanes=lanes if i % 2 else None,
            )
            for i in range(batch.size)
        ]
    )
    predictor = baselines.get_baseline(name, **kwargs)
    assert isinstance(predictor, Predictor)
    assert isinstance(predictor.name, str) and predictor.name
    prediction = predictor.predict(batch, 6)
    assert isinstance(prediction, Prediction)
    assert prediction.trajectories.shape == (6, 6, F, 2)
    assert prediction.probabilities.shape == (6, 6)
    assert torch.isfinite(prediction.trajectories).all()
    assert (prediction.probabilities >= 0).all()
    torch.testing.assert_close(prediction.probabilities.sum(1), torch.ones(6), rtol=0, atol=1e-5)
    assert (name in baselines.ORACLES) == ("ground truth" in predictor.name)
    assert (name in baselines.ORACLES) == bool(getattr(predictor, "oracle", False))


def test_registry_rejects_unknown_names():
    with pytest.raises(ConfigError, match="unknown baseline"):
        baselines.get_baseline("kalman")
    with pytest.raises(ConfigError):
        physics.PhysicsOracle(criterion="l1")
