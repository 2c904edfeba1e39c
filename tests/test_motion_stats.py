"""Motion statistics (trajbench.converters.synthetic.motion): hand-computed tracks, and a small
synthetic dataroot against the committed figures of the real scenes."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from trajbench.converters.synthetic import SynthConfig, annotation, write_dataroot
from trajbench.converters.synthetic.annotation import annotate
from trajbench.converters.synthetic.keyframes import keyframe_times_us, sweep_offsets
from trajbench.converters.synthetic.motion import (
    REL_TOLERANCE,
    RESOLUTION,
    compare_motion,
    dataroot_rows,
    motion_of_rows,
    real_motion_stats,
)

H, F = 5, 12


def _row(track: np.ndarray, sample_id: str, connector: bool = False, **extra: Any) -> dict:
    """A sample row whose target follows ``track`` (17, 2): 5 history points, 12 future."""
    neighbours = extra.get("neighbours", np.zeros((0, H, 2)))
    return {
        "sample_id": sample_id,
        "timestamp": extra.get("timestamp", 0),
        "scene_name": "scene-0001",
        "target_history": track[:H].ravel(),
        "target_history_mask": np.ones(H, dtype=bool),
        "target_future": track[H:].ravel(),
        "target_future_mask": np.ones(F, dtype=bool),
        "neighbor_id": [f"n{i}" for i in range(len(neighbours))],
        "neighbor_history": neighbours.ravel(),
        "neighbor_history_mask": np.ones((len(neighbours), H), dtype=bool).ravel(),
        "lane_is_connector": np.array([connector]),
    }


def test_a_straight_track_at_constant_speed() -> None:
    t = np.arange(H + F) * 0.5
    track = np.stack([np.zeros_like(t), 8.0 * t], axis=1)  # 8 m/s along +y
    stats = motion_of_rows([_row(track, "a"), _row(track, "a")])["targets"]
    assert stats["tracks"] == 1  # the repeated sample id counts once
    assert stats["speed_mps"]["mean"] == pytest.approx(8.0)
    assert stats["speed_mps"]["count"] == H + F - 1
    assert stats["longitudinal_acceleration_mps2"]["p90"] == pytest.approx(0.0, abs=1e-9)
    assert stats["yaw_rate_radps"]["mean"] == pytest.approx(0.0, abs=1e-9)
    assert stats["stopped_fraction"] == 0.0
    assert stats["turning_at_junction_fraction"] == 0.0
    assert stats["constant_velocity_fde_6s_m"]["mean"] == pytest.approx(0.0, abs=1e-9)


def test_braking_to_a_stop_and_a_turn_at_a_junction() -> None:
    # chord speeds 10 (four), then 1 m/s less per 0.5 s down to 0, then standing
    speeds = [10.0] * 4 + [9.0, 8.0, 7.0, 6.0, 5.0, 4.0, 3.0, 2.0, 1.0, 0.0, 0.0, 0.0]
    y = np.concatenate([[0.0], np.cumsum(np.array(speeds) * 0.5)])
    braking = np.stack([np.zeros_like(y), y], axis=1)
    # a quarter circle of radius 20 m at 5 m/s: yaw rate 0.25 rad/s, heading change 90 deg
    radius = 20.0
    a = np.linspace(0.0, math.pi / 2, H + F)
    turn = np.stack([radius * (1 - np.cos(a)), radius * np.sin(a)], axis=1)
    stats = motion_of_rows([_row(braking, "b"), _row(turn, "c", connector=True)])["targets"]
    # stopped: the last three chords of the braking track (0, 0, 0) of 32 chords
    assert stats["stopped_fraction"] == pytest.approx(3 / 32)
    # |acceleration|: 2 m/s^2 for the ten braking pairs (10 -> 9 ... 1 -> 0), else 0
    accel = stats["longitudinal_acceleration_mps2"]
    assert accel["count"] == 30
    assert accel["mean"] == pytest.approx(2.0 * 10 / 30, abs=1e-6)
    # yaw rate of chords of the circle: each turns by the arc step / radius over 0.5 s
    step = (math.pi / 2) / 16
    assert stats["yaw_rate_radps"]["p90"] == pytest.approx(step / 0.5, rel=1e-6)
    assert stats["turning_at_junction_fraction"] == pytest.approx(0.5)  # the turn only
    # constant velocity: p0 + 12 (p0 - p1), against the 6 s point
    braking_fde = abs(y[4] + 12 * (y[4] - y[3]) - y[-1])
    turn_fde = np.linalg.norm(turn[4] + 12 * (turn[4] - turn[3]) - turn[-1])
    fde = stats["constant_velocity_fde_6s_m"]
    assert fde["count"] == 2
    assert fde["mean"] == pytest.approx((braking_fde + turn_fde) / 2)
    assert braking_fde == pytest.approx(60.0 - 22.5)  # 10 m/s for 6 s against 22.5 m braking


def test_all_agents_take_each_agent_and_time_once() -> None:
    t = np.arange(H + F) * 0.5
    track = np.stack([np.zeros_like(t), 5.0 * t], axis=1)
    walker = np.stack([1.2 * np.arange(H) * 0.5, np.zeros(H)], axis=1)[None]
    rows = [
        _row(track, "a", neighbours=walker, timestamp=1),
        _row(track, "b", neighbours=walker, timestamp=1),  # the same neighbour, same time
        _row(track, "c", neighbours=walker, timestamp=2),
    ]
    agents = motion_of_rows(rows)["all_agents"]
    assert agents["tracks"] == 2
    assert agents["speed_mps"]["mean"] == pytest.approx(1.2)


def test_compare_motion_flags_a_figure_more_than_the_tolerance_away() -> None:
    real = real_motion_stats()["motion"]
    same = compare_motion(real, real)
    assert same and all(r["within"] and r["relative_difference"] == 0 for r in same)
    shifted = {g: dict(v) for g, v in real.items()}
    shifted["targets"]["stopped_fraction"] = real["targets"]["stopped_fraction"] * (
        1 + 1.5 * REL_TOLERANCE
    )
    flagged = [r for r in compare_motion(shifted, real) if not r["within"]]
    assert [(r["group"], r["statistic"]) for r in flagged] == [("targets", "stopped_fraction")]


POOLED_SEEDS = (0, 1, 2, 3)


@pytest.fixture(scope="module")
def seed_rows(tmp_path_factory: pytest.TempPathFactory) -> dict[int, list[dict[str, Any]]]:
    """Shard rows of the default `trajbench synth` dataroot of each of POOLED_SEEDS."""
    out = {}
    for seed in POOLED_SEEDS:
        config = SynthConfig(seed=seed)
        root = write_dataroot(tmp_path_factory.mktemp(f"motion-{seed}") / "dataroot", config)
        out[seed] = dataroot_rows(root, config.version, prefix=f"{seed}/")
    return out


@pytest.fixture(scope="module")
def synthetic_motion(seed_rows: dict[int, list[dict[str, Any]]]) -> dict[str, Any]:
    return motion_of_rows(seed_rows[0])  # the default dataroot of `trajbench synth`


def test_the_committed_real_figures_are_the_eight_real_scenes() -> None:
    real = real_motion_stats()
    assert "ScenarioNet" in real["source"]
    targets = real["motion"]["targets"]
    assert targets["tracks"] > 900 and real["motion"]["all_agents"]["tracks"] > 5000
    assert 0 < targets["speed_mps"]["p10"] < targets["speed_mps"]["mean"] < 20


# Figures of the default dataroot (seed 0) that are not within the tolerance of the real
# scenes, with the largest |relative difference| each may show; every other figure must be
# within REL_TOLERANCE. The generator was chosen on seeds 1-3 and 5-17 (never on seed 0);
# seeds 0-17 pooled match 19 of the 24 figures (benchmarks/results/motion-stats.json has
# every seed, the pool and the spread): six scenes hold a few dozen target vehicles, so
# one seed's figures scatter by tens of percent around the pool's, and seed 0 is a slow,
# queued draw.
NOT_MATCHED = {
    ("targets", "speed_mps", "mean"): 0.5,
    ("targets", "speed_mps", "p10"): 0.95,
    ("targets", "speed_mps", "p90"): 0.4,
    ("targets", "longitudinal_acceleration_mps2", "p10"): 1.0,
    ("targets", "yaw_rate_radps", "mean"): 0.4,
    ("targets", "yaw_rate_radps", "p90"): 0.55,
    ("targets", "stopped_fraction", "value"): 1.5,
    ("targets", "turning_at_junction_fraction", "value"): 0.6,
    ("targets", "constant_velocity_fde_6s_m", "p10"): 0.4,
    ("all_agents", "speed_mps", "mean"): 0.45,
    ("all_agents", "speed_mps", "p90"): 0.5,
    ("all_agents", "yaw_rate_radps", "mean"): 0.6,
    ("all_agents", "yaw_rate_radps", "p10"): 0.7,
    ("all_agents", "yaw_rate_radps", "p90"): 0.65,
}
# The same for seeds 0-3 pooled (every dataroot's samples together).
POOLED_NOT_MATCHED = {
    ("targets", "speed_mps", "p10"): 0.45,
    ("targets", "speed_mps", "mean"): 0.3,
    ("targets", "longitudinal_acceleration_mps2", "p10"): 0.35,
    ("targets", "yaw_rate_radps", "p90"): 0.45,
    ("targets", "constant_velocity_fde_6s_m", "mean"): 0.45,
    ("all_agents", "yaw_rate_radps", "p90"): 0.5,
}
NEAR_ZERO = [
    ("targets", "longitudinal_acceleration_mps2", "p10"),
    ("targets", "yaw_rate_radps", "p10"),
    ("all_agents", "yaw_rate_radps", "p10"),
]


def _check(stats: dict[str, Any], not_matched: dict[tuple[str, str, str], float]) -> dict:
    rows = compare_motion(stats, real_motion_stats()["motion"])
    assert len(rows) == 24
    by_key = {(r["group"], r["statistic"], r["key"]): r for r in rows}
    assert set(not_matched) <= set(by_key)
    for key, row in by_key.items():
        bound = not_matched.get(key, REL_TOLERANCE)
        assert abs(row["relative_difference"]) <= bound, (key, row)
    # the near-zero 10th percentiles come from keyframe timing and millimetre boxes, as
    # the real ones do: within one resolution step of the real figure
    for key in NEAR_ZERO:
        row = by_key[key]
        assert row["real"] < RESOLUTION[key[1]] and row["within_resolution"], (key, row)
    return by_key


def test_a_default_dataroot_moves_like_the_real_scenes(synthetic_motion: dict[str, Any]) -> None:
    by_key = _check(synthetic_motion, NOT_MATCHED)
    # the constant-velocity baseline's minFDE_1 (the mean 6 s error) above all
    assert by_key[("targets", "constant_velocity_fde_6s_m", "mean")]["within"]


def test_four_default_dataroots_pooled_move_like_the_real_scenes(
    seed_rows: dict[int, list[dict[str, Any]]],
) -> None:
    pooled = motion_of_rows([row for seed in POOLED_SEEDS for row in seed_rows[seed]])
    _check(pooled, POOLED_NOT_MATCHED)


def test_the_resolution_is_one_millimetre_per_step() -> None:
    # 1 mm in 0.5 s; 1 mm in 0.5 s per 0.5 s; 1 mm across a 1 m chord (2 m/s) per 0.5 s
    assert RESOLUTION["speed_mps"] == pytest.approx(0.002)
    assert RESOLUTION["longitudinal_acceleration_mps2"] == pytest.approx(0.004)
    assert RESOLUTION["yaw_rate_radps"] == pytest.approx(0.002)
    real = real_motion_stats()["motion"]
    rows = compare_motion(real, real)
    assert all(r["within_resolution"] == (r["statistic"] in RESOLUTION) for r in rows)


def test_a_waiting_car_keeps_its_box_and_a_moving_one_is_interpolated() -> None:
    # braking at 2 m/s^2 from 5 m/s, 2.5 s standing, pulling away at 2 m/s^2 (every 0.5 s)
    speed = np.array([5.0, 5.0, 4.0, 3.0, 2.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 4.0])
    x = np.concatenate([[0.0], np.cumsum(0.25 * (speed[:-1] + speed[1:]))])
    xy = np.stack([x, np.zeros_like(x)], axis=1)
    yaw = np.zeros(len(x))
    times = 0.5 * np.arange(len(x))
    out_xy, out_yaw = annotate(xy, yaw, times, "vehicle", np.random.default_rng(0), speed)
    standing = slice(6, 11)
    assert np.all(out_xy[standing] == out_xy[6]) and np.all(out_yaw[standing] == out_yaw[6])
    # the held box is where the car stands, up to anchor noise (0.15 m along, 0.04 across)
    # and the interpolation between anchors over the braking (a box between two anchors
    # lies on their chord, behind the decelerating car)
    assert np.abs(out_xy[6] - xy[6]).max() < 1.0
    assert (
        np.all(np.diff(out_xy[:4, 0]) > 1.0) and out_xy[-1, 0] - out_xy[10, 0] > 3.0
    )  # 4 m driven
    # without speeds nothing is held: the standing keyframes move by annotation noise
    free_xy, _ = annotate(xy, yaw, times, "vehicle", np.random.default_rng(0))
    assert np.ptp(free_xy[standing, 0]) > 0.0


def test_boxes_between_anchors_are_interpolated_in_time(monkeypatch: pytest.MonkeyPatch) -> None:
    # only the first and last keyframes are anchors; the keyframes are unevenly timed
    monkeypatch.setattr(annotation, "ANCHOR_PROBABILITY", 0.0)
    times = 0.5 * np.arange(9) + 0.05 * np.array([0, 0, 1, 1, 0, -1, 0, 0, 0])
    xy = np.stack([10.0 * times, np.zeros_like(times)], axis=1)  # 10 m/s along +x
    out_xy, _ = annotate(xy, np.zeros(len(times)), times, "vehicle", np.random.default_rng(3))
    share = (times - times[0]) / (times[-1] - times[0])
    expected = out_xy[0] + share[:, None] * (out_xy[-1] - out_xy[0])
    np.testing.assert_allclose(out_xy, expected, atol=1e-12)
    # so the chords of a keyframe a sweep off differ by 10 m/s * 50 ms, not by noise
    chords = np.linalg.norm(np.diff(out_xy, axis=0), axis=1)
    speed = np.linalg.norm(out_xy[-1] - out_xy[0]) / (times[-1] - times[0])
    np.testing.assert_allclose(chords, speed * np.diff(times), rtol=1e-9)
    assert chords.max() - chords.min() > 0.9  # 0.4 s and 0.6 s steps at about 10 m/s


def test_sweep_offsets_have_the_configured_share_and_run_length() -> None:
    offsets = sweep_offsets(200_000, 0.1, 2.25, np.random.default_rng(0))
    off = offsets != 0
    assert set(np.unique(offsets)) == {-1, 0, 1}
    assert off.mean() == pytest.approx(0.1, abs=0.005)
    starts = np.flatnonzero(off[1:] & ~off[:-1]).size + int(off[0])
    assert off.sum() / starts == pytest.approx(2.25, rel=0.03)  # mean run length
    inside = off[1:] & off[:-1]
    assert np.all(offsets[1:][inside] == offsets[:-1][inside])  # a run keeps its sign
    assert not sweep_offsets(50, 0.0, 2.25, np.random.default_rng(0)).any()


def test_keyframe_times_stay_on_the_grid_within_a_sweep() -> None:
    times = keyframe_times_us(41, 0.5, 0.1, 2.25, np.random.default_rng(1)) / 1e6
    assert times[0] == 0.0 and np.all(np.diff(times) > 0.39)
    grid = times - 0.5 * np.arange(41)
    sweeps = np.round(grid / 0.05)
    assert np.all(np.abs(grid - 0.05 * sweeps) <= 0.001 + 1e-6)
    assert np.all(times[12:] - times[:-12] < 6.15)
