"""AV2 metrics (trajbench.eval.av2_metrics) against the av2 package's own functions.

The av2 package scores one track (or one scenario's tracks) at a time with per-mode
functions; the AV2 metrics are "take the min-FDE mode (world), read its ADE, FDE, miss,
brier". Each case below composes av2's functions that way, sample by sample, and
compares to our vectorised values to 1e-9 on random cases; two hand-computed cases
pin the conventions (the min-FDE mode's ADE, the strict 2 m miss).
"""

from __future__ import annotations

import numpy as np
import pytest

from trajbench.eval import metrics
from trajbench.eval.av2_metrics import (
    av2_single_agent_metrics,
    av2_single_agent_per_sample,
    av2_world_metrics,
    av2_world_per_scenario,
)

av2_metrics = pytest.importorskip("av2.datasets.motion_forecasting.eval.metrics")

TOL = 1e-9


def _random_case(rng: np.random.Generator, b: int, k: int = 6, f: int = 60):
    """Futures along random headings and speeds, modes scattered around them."""
    t = np.arange(1, f + 1)[None, :, None] * 0.1
    heading = rng.uniform(-np.pi, np.pi, (b, 1, 1))
    speed = rng.uniform(0.0, 15.0, (b, 1, 1))
    start = rng.uniform(-500, 500, (b, 1, 2))
    direction = np.concatenate([np.cos(heading), np.sin(heading)], axis=-1)
    future = start + speed * t * direction
    noise = rng.normal(0.0, 1.0, (b, k, 1, 2)) * t[:, None] * rng.uniform(0.1, 2.0, (b, k, 1, 1))
    traj = future[:, None] + noise
    probs = rng.dirichlet(np.ones(k), size=b)
    return traj, probs, future


def _av2_single(traj, probs, future, k):
    """av2's per-mode functions on the top-k modes of each sample, min-FDE mode picked."""
    out = {name: [] for name in ("ade", "fde", "miss", "brier")}
    for p_traj, p, gt in zip(traj, probs, future, strict=True):
        order = np.argsort(-p, kind="stable")[:k]
        p_traj, p = p_traj[order], p[order]
        fde = av2_metrics.compute_fde(p_traj, gt)
        best = int(np.argmin(fde))
        out["ade"].append(av2_metrics.compute_ade(p_traj, gt)[best])
        out["fde"].append(fde[best])
        out["miss"].append(av2_metrics.compute_is_missed_prediction(p_traj, gt)[best])
        out["brier"].append(av2_metrics.compute_brier_fde(p_traj, gt, p)[best])
    return {name: np.asarray(values, np.float64) for name, values in out.items()}


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("k", [1, 3, 6])
def test_single_agent_equals_av2(seed: int, k: int) -> None:
    traj, probs, future = _random_case(np.random.default_rng(seed), b=200)
    ours = av2_single_agent_per_sample(traj, probs, future, k=k)
    theirs = _av2_single(traj, probs, future, k)
    np.testing.assert_allclose(ours[f"av2_minADE_{k}"], theirs["ade"], rtol=0, atol=TOL)
    np.testing.assert_allclose(ours[f"av2_minFDE_{k}"], theirs["fde"], rtol=0, atol=TOL)
    np.testing.assert_array_equal(ours[f"av2_MR_{k}"], theirs["miss"].astype(np.float64))
    np.testing.assert_allclose(ours[f"av2_brier_minFDE_{k}"], theirs["brier"], rtol=0, atol=TOL)
    # the random cases hit and miss both
    assert 0.0 < ours[f"av2_MR_{k}"].mean() < 1.0
    means = av2_single_agent_metrics(traj, probs, future, ks=(k,))
    assert means[f"av2_minADE_{k}"] == pytest.approx(theirs["ade"].mean(), abs=TOL)


def test_min_ade_is_the_min_fde_modes_ade() -> None:
    """Mode 0 ends 1 m off after a 3 m detour (ADE 2.0), mode 1 runs 1.5 m off all along
    (ADE 1.5, FDE 1.5): AV2 picks mode 0 by its endpoint and reports ADE 2.0; the
    nuScenes minADE is 1.5. Brier: 1.0 + (1 - 0.25)^2."""
    future = np.zeros((1, 2, 2))
    traj = np.array([[[[3.0, 0.0], [1.0, 0.0]], [[1.5, 0.0], [1.5, 0.0]]]])
    probs = np.array([[0.25, 0.75]])
    ours = av2_single_agent_per_sample(traj, probs, future, k=2)
    assert ours["av2_minADE_2"][0] == pytest.approx(2.0)
    assert ours["av2_minFDE_2"][0] == pytest.approx(1.0)
    assert ours["av2_brier_minFDE_2"][0] == pytest.approx(1.0 + 0.75**2)
    assert metrics.min_ade(traj, probs, future, 2)[0] == pytest.approx(1.5)


def test_miss_is_strictly_over_two_metres() -> None:
    future = np.zeros((2, 1, 2))
    traj = np.array([[[[2.0, 0.0]]], [[[2.0 + 1e-6, 0.0]]]])
    ours = av2_single_agent_per_sample(traj, np.ones((2, 1)), future, k=1)
    np.testing.assert_array_equal(ours["av2_MR_1"], [0.0, 1.0])


def test_out_of_range_probabilities_are_refused() -> None:
    traj, probs, future = _random_case(np.random.default_rng(0), b=2)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        av2_single_agent_per_sample(traj, probs + 1.0, future)


def _scenarios(rng: np.random.Generator, count: int):
    trajs, probs, futures, index = [], [], [], []
    for s in range(count):
        m = int(rng.integers(1, 6))
        traj, _, future = _random_case(rng, b=m)
        world_p = rng.dirichlet(np.ones(6))
        trajs.append(traj)
        futures.append(future)
        probs.append(np.repeat(world_p[None], m, axis=0))
        index += [s] * m
    return (
        np.concatenate(trajs),
        np.concatenate(probs),
        np.concatenate(futures),
        np.asarray(index),
    )


@pytest.mark.parametrize("seed", [0, 1])
def test_world_metrics_equal_av2(seed: int) -> None:
    traj, probs, future, index = _scenarios(np.random.default_rng(seed), count=60)
    per = av2_world_per_scenario(traj, probs, future, index)
    ade, fde, brier, misses, actors = [], [], [], [], []
    for s in range(index.max() + 1):
        rows = index == s
        world_traj, gt, p = traj[rows], future[rows], probs[rows][0]
        world_fde = av2_metrics.compute_world_fde(world_traj, gt)
        best = int(np.argmin(world_fde))
        fde.append(world_fde[best])
        ade.append(av2_metrics.compute_world_ade(world_traj, gt)[best])
        brier.append(av2_metrics.compute_world_brier_fde(world_traj, gt, p)[best])
        missed = av2_metrics.compute_world_misses(world_traj, gt)[:, best]
        misses.append(missed.sum())
        actors.append(len(missed))
        assert per["best_world"][s] == best
    np.testing.assert_allclose(per["av2_world_minADE"], ade, rtol=0, atol=TOL)
    np.testing.assert_allclose(per["av2_world_minFDE"], fde, rtol=0, atol=TOL)
    np.testing.assert_allclose(per["av2_world_brier_minFDE"], brier, rtol=0, atol=TOL)
    np.testing.assert_array_equal(per["misses"], misses)
    np.testing.assert_array_equal(per["actors"], actors)
    assert 0 < sum(misses) < sum(actors)
    summary = av2_world_metrics(traj, probs, future, index)
    assert summary["av2_world_MR_6"] == pytest.approx(sum(misses) / sum(actors), abs=TOL)
    assert summary["av2_world_minFDE_6"] == pytest.approx(np.mean(fde), abs=TOL)


def test_one_track_worlds_are_the_single_agent_metrics() -> None:
    traj, probs, future = _random_case(np.random.default_rng(5), b=50)
    world = av2_world_per_scenario(traj, probs, future, np.arange(50))
    single = av2_single_agent_per_sample(traj, probs, future, k=6)
    np.testing.assert_allclose(world["av2_world_minADE"], single["av2_minADE_6"], atol=TOL)
    np.testing.assert_allclose(world["av2_world_brier_minFDE"], single["av2_brier_minFDE_6"])
    np.testing.assert_array_equal(world["track_missed"], single["av2_MR_6"])


def test_world_probabilities_must_be_shared() -> None:
    traj, probs, future = _random_case(np.random.default_rng(0), b=2)
    with pytest.raises(ValueError, match="share"):
        av2_world_per_scenario(traj, probs, future, np.array([0, 0]))
