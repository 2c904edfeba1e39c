"""Motion statistics (trajbench.converters.synthetic.motion): hand-computed tracks, and a small
synthetic dataroot against the committed figures of the real scenes."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from trajbench.converters.synthetic import SynthConfig, write_dataroot
from trajbench.converters.synthetic.annotation import annotate
from trajbench.converters.synthetic.motion import (
    REL_TOLERANCE,
    RESOLUTION,
    compare_motion,
    dataroot_motion_stats,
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


@pytest.fixture(scope="module")
def synthetic_motion(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    config = SynthConfig()  # the default dataroot of `trajbench synth`
    root = write_dataroot(tmp_path_factory.mktemp("motion") / "dataroot", config)
    return dataroot_motion_stats(root, config.version)


def test_the_committed_real_figures_are_the_eight_real_scenes() -> None:
    real = real_motion_stats()
    assert "ScenarioNet" in real["source"]
    targets = real["motion"]["targets"]
    assert targets["tracks"] > 900 and real["motion"]["all_agents"]["tracks"] > 5000
    assert 0 < targets["speed_mps"]["p10"] < targets["speed_mps"]["mean"] < 20


# Figures of the default dataroot (seed 0) that are not within the tolerance of the real
# scenes (benchmarks/results/motion-stats.json has their values and the spread over
# seeds): the near-zero 10th percentiles of |acceleration| and |yaw rate|, which lie
# below the millimetre resolution of the boxes (checked against it below), the 10th
# percentile of the constant-velocity error and the 90th percentile of all agents'
# |acceleration|.
NEAR_ZERO = {
    ("targets", "longitudinal_acceleration_mps2", "p10"),
    ("targets", "yaw_rate_radps", "p10"),
    ("all_agents", "yaw_rate_radps", "p10"),
}
NOT_MATCHED = {
    ("targets", "constant_velocity_fde_6s_m", "p10"),
    ("all_agents", "longitudinal_acceleration_mps2", "p90"),
}


def test_a_default_dataroot_moves_like_the_real_scenes(synthetic_motion: dict[str, Any]) -> None:
    rows = compare_motion(synthetic_motion, real_motion_stats()["motion"])
    assert len(rows) == 24
    by_key = {(r["group"], r["statistic"], r["key"]): r for r in rows}
    assert (NEAR_ZERO | NOT_MATCHED) <= set(by_key)
    # the constant-velocity baseline's minFDE_1 (the mean 6 s error) above all
    assert by_key[("targets", "constant_velocity_fde_6s_m", "mean")]["within"]
    for key in NEAR_ZERO:  # real figure and synthetic one both below the resolution
        row = by_key[key]
        assert row["real"] < RESOLUTION[key[1]] and row["within_resolution"], (key, row)
    off = [(k, round(r["relative_difference"], 2)) for k, r in by_key.items() if not r["within"]]
    assert {k for k, _ in off} <= NEAR_ZERO | NOT_MATCHED, off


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
    out_xy, out_yaw = annotate(xy, yaw, "vehicle", np.random.default_rng(0), speed)
    standing = slice(6, 11)
    assert np.all(out_xy[standing] == out_xy[6]) and np.all(out_yaw[standing] == out_yaw[6])
    # the held box is where the car stands, up to anchor noise (0.15 m along, 0.04 across)
    assert np.abs(out_xy[6] - xy[6]).max() < 0.5
    assert (
        np.all(np.diff(out_xy[:4, 0]) > 1.0) and out_xy[-1, 0] - out_xy[10, 0] > 3.0
    )  # 4 m driven
    # without speeds nothing is held: the standing keyframes move by annotation noise
    free_xy, _ = annotate(xy, yaw, "vehicle", np.random.default_rng(0))
    assert np.ptp(free_xy[standing, 0]) > 0.0
