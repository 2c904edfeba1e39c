"""AV2 ChallengeSubmission Parquet: a constant-velocity submission round-trips.

Targets on AV2's grid (50 observed steps, the 50th the current one, 60 future, 10 Hz)
built as arrays: a single-agent set (one focal track per scenario) and a multi-agent
set (1-4 scored tracks per scenario). Constant-velocity predictions (six speed scales of
the last observed velocity) are written in a run's ``predictions_<split>.parquet``
layout, exported (``read_predictions`` -> ``align`` -> ``export_arrays``, the steps of
``export_run``), read back with av2's ``ChallengeSubmission.from_parquet``, and scored:
the scores equal av2's metric functions on the arrays av2 read, to 1e-9.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from trajbench.core.errors import DataError
from trajbench.eval.submission import GroundTruth, export_arrays, read_predictions, score_av2
from trajbench.eval.submission.export import align

submission_module = pytest.importorskip("av2.datasets.motion_forecasting.eval.submission")
av2_metrics = pytest.importorskip("av2.datasets.motion_forecasting.eval.metrics")

TOL = 1e-9
HISTORY, FUTURE, DT = 50, 60, 0.1
SCALES = np.array([0.0, 0.7, 0.85, 1.0, 1.15, 1.3])
PROBABILITIES = np.array([0.06, 0.13, 0.22, 0.32, 0.17, 0.10])


def _tracks(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Global histories [n, 50, 2] and futures [n, 60, 2] along arcs of random curvature."""
    t = (np.arange(HISTORY + FUTURE) - (HISTORY - 1)) * DT
    speed = rng.uniform(1.0, 12.0, (n, 1))
    yaw0 = rng.uniform(-np.pi, np.pi, (n, 1))
    rate = rng.uniform(-0.04, 0.04, (n, 1))
    heading = yaw0 + rate * t
    step = speed[:, :, None] * DT * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    path = np.cumsum(step, axis=1) + rng.uniform(-3000, 3000, (n, 1, 2))
    return path[:, :HISTORY], path[:, HISTORY:]


def _constant_velocity(history: np.ndarray) -> np.ndarray:
    """[n, 6, 60, 2]: x_j = p_49 + j * scale * (p_49 - p_48), j = 1..60."""
    velocity = history[:, -1] - history[:, -2]
    j = np.arange(1, FUTURE + 1)[None, None, :, None]
    return history[:, -1][:, None, None] + j * SCALES[None, :, None, None] * velocity[:, None, None]


def _targets(rng: np.random.Generator, tracks_per_scenario: list[int]):
    scenario, track = [], []
    for s, m in enumerate(tracks_per_scenario):
        scenario += [f"scn-{s:03d}"] * m
        track += [str(1000 + s * 10 + i) for i in range(m)]
    history, future = _tracks(rng, len(scenario))
    ids = [f"{s}_{t}" for s, t in zip(scenario, track, strict=True)]
    truth = GroundTruth.from_arrays("fixture/val", ids, future, scenario=scenario, track=track)
    return truth, history


def _write_predictions(path, ids: list[str], traj: np.ndarray, probs: np.ndarray) -> None:
    """A run's predictions file: one row per sample and mode (float32 probabilities)."""
    n, k, f, _ = traj.shape
    offsets = pa.array(np.arange(0, n * k * f * 2 + 1, f * 2, dtype=np.int32))
    pq.write_table(
        pa.table(
            {
                "sample_id": [i for i in ids for _ in range(k)],
                "mode": pa.array(np.tile(np.arange(k, dtype=np.int16), n)),
                "probability": pa.array(probs.reshape(-1).astype(np.float32)),
                "trajectory_global": pa.ListArray.from_arrays(offsets, pa.array(traj.reshape(-1))),
            }
        ),
        path,
    )


@pytest.fixture(params=["single-agent", "multi-agent"])
def round_trip(request, tmp_path):
    rng = np.random.default_rng(7)
    counts = [1] * 40 if request.param == "single-agent" else [1, 2, 3, 4, 2, 3, 1, 4, 2, 3]
    truth, history = _targets(rng, counts)
    traj = _constant_velocity(history)
    probs = np.repeat(PROBABILITIES[None], len(truth), axis=0)
    # the run's rows come in another order than the truth's: export joins by sample id
    order = rng.permutation(len(truth))
    _write_predictions(
        tmp_path / "predictions_val.parquet",
        [truth.sample_id[i] for i in order],
        traj[order],
        probs[order],
    )
    ids, read_traj, read_probs = read_predictions(tmp_path / "predictions_val.parquet")
    assert read_traj.shape[1:] == (6, FUTURE, 2)  # the grid comes from the file
    aligned_traj, aligned_probs = align(truth, ids, read_traj, read_probs, "predictions")
    out = tmp_path / "submission.parquet"
    summary = export_arrays("av2", out, truth, aligned_traj, aligned_probs)
    assert summary["future_steps"] == FUTURE
    return request.param, truth, traj, out


def test_challenge_submission_reads_the_export(round_trip) -> None:
    _, truth, traj, out = round_trip
    submission = submission_module.ChallengeSubmission.from_parquet(out)
    assert set(submission.predictions) == set(truth.scenario)
    for n, (s, t) in enumerate(zip(truth.scenario, truth.track, strict=True)):
        probs, tracks = submission.predictions[s]
        assert probs.sum() == pytest.approx(1.0, abs=1e-12)
        order = np.argsort(-PROBABILITIES, kind="stable")
        np.testing.assert_array_equal(tracks[t], traj[n][order])  # exact, global frame
        np.testing.assert_allclose(probs, PROBABILITIES[order], atol=1e-7)


def test_score_equals_av2_on_the_arrays_av2_read(round_trip) -> None:
    task, truth, _, out = round_trip
    submission = submission_module.ChallengeSubmission.from_parquet(out)
    scores = score_av2(out, truth)
    assert scores["task"] == task
    got = scores["metrics"]
    gt = {
        (s, t): truth.future[n]
        for n, (s, t) in enumerate(zip(truth.scenario, truth.track, strict=True))
    }
    ade, fde, miss, brier = [], [], [], []
    world = {"ade": [], "fde": [], "brier": [], "missed": 0, "actors": 0}
    for s, (probs, tracks) in submission.predictions.items():
        for t, forecast in tracks.items():
            f = av2_metrics.compute_fde(forecast, gt[(s, t)])
            best = int(np.argmin(f))
            ade.append(av2_metrics.compute_ade(forecast, gt[(s, t)])[best])
            fde.append(f[best])
            miss.append(av2_metrics.compute_is_missed_prediction(forecast, gt[(s, t)])[best])
            brier.append(av2_metrics.compute_brier_fde(forecast, gt[(s, t)], probs)[best])
        forecasts = np.stack([tracks[t] for t in tracks])
        truths = np.stack([gt[(s, t)] for t in tracks])
        world_fde = av2_metrics.compute_world_fde(forecasts, truths)
        best = int(np.argmin(world_fde))
        world["fde"].append(world_fde[best])
        world["ade"].append(av2_metrics.compute_world_ade(forecasts, truths)[best])
        world["brier"].append(av2_metrics.compute_world_brier_fde(forecasts, truths, probs)[best])
        missed = av2_metrics.compute_world_misses(forecasts, truths)[:, best]
        world["missed"] += int(missed.sum())
        world["actors"] += len(missed)
    assert abs(got["av2_minADE_6"] - np.mean(ade)) < TOL
    assert abs(got["av2_minFDE_6"] - np.mean(fde)) < TOL
    assert abs(got["av2_MR_6"] - np.mean(miss)) < TOL
    assert abs(got["av2_brier_minFDE_6"] - np.mean(brier)) < TOL
    assert abs(got["av2_world_minADE_6"] - np.mean(world["ade"])) < TOL
    assert abs(got["av2_world_minFDE_6"] - np.mean(world["fde"])) < TOL
    assert abs(got["av2_world_brier_minFDE_6"] - np.mean(world["brier"])) < TOL
    assert abs(got["av2_world_MR_6"] - world["missed"] / world["actors"]) < TOL
    # curved tracks: some hits, some misses
    assert 0.0 < got["av2_MR_6"] < 1.0 and 0.0 < got["av2_world_MR_6"] < 1.0


def test_export_refuses_another_grid(round_trip) -> None:
    _, truth, traj, out = round_trip
    short = GroundTruth.from_arrays("twelve/val", truth.sample_id, truth.future[:, :12])
    with pytest.raises(DataError, match="av2 submissions hold 60 future steps"):
        export_arrays(
            "av2", out.with_name("x.parquet"), short, traj[:, :, :12], np.ones((len(truth), 6)) / 6
        )
    assert not out.with_name("x.parquet").exists()
