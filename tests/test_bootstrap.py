"""trajbench.eval.bootstrap: the paired two-level bootstrap against hand-computed cases and a
direct re-implementation with the same generator."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from trajbench.core.errors import ConfigError
from trajbench.eval.bootstrap import (
    Interval,
    bootstrap_mean,
    check_resamples,
    format_interval,
    paired_bootstrap,
    resample_means,
)


def _direct(d: np.ndarray, resamples: int, seed: int) -> np.ndarray:
    """The docstring's formula, one resample at a time."""
    rng = np.random.default_rng(seed)
    s, n = d.shape
    seeds = rng.integers(0, s, size=(resamples, s))
    samples = rng.integers(0, n, size=(resamples, n))
    return np.array(
        [np.mean([d[i, samples[b]].mean() for i in seeds[b]]) for b in range(resamples)]
    )


def test_constant_differences_give_a_zero_width_interval() -> None:
    rng = np.random.default_rng(1)
    reference = rng.gamma(2.0, 1.5, size=(3, 40))  # very different samples
    interval = paired_bootstrap(reference + 0.25, reference, resamples=500, seed=3)
    assert interval.estimate == pytest.approx(0.25)
    assert interval.low == pytest.approx(0.25) and interval.high == pytest.approx(0.25)
    assert interval.excludes_zero and (interval.seeds, interval.samples) == (3, 40)


def test_matches_a_direct_reimplementation_with_the_same_generator() -> None:
    rng = np.random.default_rng(7)
    variant, reference = rng.normal(1.0, 1.0, (3, 17)), rng.normal(0.8, 1.0, (3, 17))
    d = variant - reference
    expected = _direct(d, 300, seed=11)
    np.testing.assert_allclose(resample_means(d, 300, seed=11), expected, rtol=0, atol=1e-12)
    interval = paired_bootstrap(variant, reference, resamples=300, seed=11)
    low, high = np.percentile(expected, [2.5, 97.5])
    assert (interval.low, interval.high) == pytest.approx((low, high), abs=1e-12)
    assert interval.estimate == pytest.approx(d.mean())
    # the same seed gives the same interval; another seed another one
    assert paired_bootstrap(variant, reference, resamples=300, seed=11) == interval
    assert paired_bootstrap(variant, reference, resamples=300, seed=12) != interval


def test_enumerable_sample_level_case() -> None:
    # one seed, two samples with differences 0 and 1: a resample's mean is 0, 0.5 or 1
    # with probabilities 1/4, 1/2, 1/4, so the 2.5 % and 97.5 % points are 0 and 1
    means = resample_means(np.array([[0.0, 1.0]]), 2000, seed=0)
    assert set(np.round(means, 12)) == {0.0, 0.5, 1.0}
    assert np.mean(means == 0.5) == pytest.approx(0.5, abs=0.05)
    interval = bootstrap_mean([0.0, 1.0], resamples=2000, seed=0)
    assert (interval.low, interval.estimate, interval.high) == (0.0, 0.5, 1.0)
    assert not interval.excludes_zero


def test_seeds_are_resampled_too() -> None:
    # two seeds that disagree completely, each constant over samples: the resampled
    # mean is 0, 0.5 or 1 (seed draws {0,0}, {0,1}/{1,0}, {1,1}): the interval is [0, 1]
    values = np.array([[0.0] * 5, [1.0] * 5])
    interval = bootstrap_mean(values, resamples=1000, seed=2)
    assert (interval.low, interval.high) == (0.0, 1.0) and interval.seeds == 2


def test_a_deterministic_baseline_row_is_broadcast_over_seeds() -> None:
    model = np.array([[1.0, 2.0, 3.0], [1.5, 2.5, 3.5]])
    baseline = np.array([2.0, 3.0, 4.0])
    interval = paired_bootstrap(baseline, model, resamples=400, seed=0)
    expected = _direct(baseline[None, :] - model, 400, seed=0)
    assert interval.estimate == pytest.approx(0.75)
    assert (interval.low, interval.high) == pytest.approx(
        tuple(np.percentile(expected, [2.5, 97.5]))
    )
    assert (interval.low, interval.high) == pytest.approx((0.5, 1.0))


def test_bad_inputs() -> None:
    with pytest.raises(ConfigError, match="bootstrap count must be >= 100"):
        check_resamples(99)
    with pytest.raises(ConfigError, match="bootstrap count must be >= 100"):
        paired_bootstrap([1.0], [1.0], resamples=10)
    assert check_resamples(100) == 100
    with pytest.raises(ValueError, match="samples"):
        paired_bootstrap(np.zeros((2, 3)), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="seeds"):
        paired_bootstrap(np.zeros((2, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        bootstrap_mean([1.0, float("nan")])


def test_format_interval() -> None:
    interval = Interval(estimate=-0.1234, low=-0.2, high=-0.05)
    assert format_interval(interval) == "-0.123 [-0.200, -0.050]"
    assert format_interval(Interval(1.0, 0.5, 1.5), decimals=2, signed=False) == "1.00 [0.50, 1.50]"


@pytest.mark.parametrize("command", ["ablate", "fewshot"])
def test_cli_refuses_a_bootstrap_count_below_100_before_training(
    command: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from shard_fixtures import write_shard_folder

    from trajbench import cli

    shards = write_shard_folder(tmp_path / "shards", {"mini_train": 8, "mini_val": 4})
    out = tmp_path / "out"
    argv = ["trajbench", command, "--shards", str(shards), "--out", str(out), "--k", "5"]
    monkeypatch.setattr(sys, "argv", [*argv, "--bootstrap", "99", "--no-progress"])
    with pytest.raises(SystemExit) as exit_info:
        cli.app()
    assert exit_info.value.code == 2
    assert "bootstrap count must be >= 100" in capsys.readouterr().err
    assert not (out / "runs").exists()


# --------------------------------------------------------------------------- scene level


def test_scene_level_hand_computed_unequal_scenes() -> None:
    # scene "a": one sample of 0; scene "b": three samples of 4, constant inside each
    # scene, so only the scene draw matters. Two scenes drawn with replacement:
    # aa -> 0, ab / ba -> (0 + 3 * 4) / 4 = 3 (the mean over samples, not over scenes,
    # which would give 2), bb -> 4; probabilities 1/4, 1/2, 1/4. Estimate 12 / 4 = 3.
    values = np.array([0.0, 4.0, 4.0, 4.0])
    scenes = ["a", "b", "b", "b"]
    means = resample_means(values, 4000, seed=3, scenes=scenes)
    assert set(np.round(means, 12)) == {0.0, 3.0, 4.0}
    share = {v: float(np.mean(np.isclose(means, v))) for v in (0.0, 3.0, 4.0)}
    assert share[0.0] == pytest.approx(0.25, abs=0.03)
    assert share[3.0] == pytest.approx(0.50, abs=0.03)
    assert share[4.0] == pytest.approx(0.25, abs=0.03)
    interval = bootstrap_mean(values, 4000, seed=3, scenes=scenes)
    assert (interval.estimate, interval.low, interval.high) == (3.0, 0.0, 4.0)
    assert interval.scenes == 2 and interval.samples == 4
    assert interval.to_dict()["scenes"] == 2


def test_scene_level_within_one_scene_is_the_sample_bootstrap() -> None:
    # one scene of two samples [0, 2]: the scene draw is always that scene, the two
    # draws inside it give means 0, 1, 2 with probabilities 1/4, 1/2, 1/4
    means = resample_means([0.0, 2.0], 4000, seed=1, scenes=["x", "x"])
    assert set(np.round(means, 12)) == {0.0, 1.0, 2.0}
    assert float(np.mean(means == 1.0)) == pytest.approx(0.5, abs=0.03)


def test_all_spread_between_scenes() -> None:
    # 4 scenes of 50 samples, every sample of scene c equal to c: no spread inside a
    # scene. The sample-level interval sees 200 "independent" samples and is narrow;
    # the scene-level one is the bootstrap of 4 scene means and is wide.
    scene_values = np.array([0.0, 1.0, 2.0, 3.0])
    values = np.repeat(scene_values, 50)
    scenes = np.repeat(["s0", "s1", "s2", "s3"], 50)
    by_sample = bootstrap_mean(values, 2000, seed=0)
    by_scene = bootstrap_mean(values, 2000, seed=0, scenes=scenes)
    assert by_sample.estimate == by_scene.estimate == 1.5
    assert by_sample.scenes is None and by_scene.scenes == 4
    # sample level: std of the mean ~ sqrt(1.25 / 200) = 0.079, 95 % half width ~0.16
    assert by_sample.high - by_sample.low < 0.4
    # scene level: every resampled mean is a mean of 4 scene values (a multiple of 1/4)
    means = resample_means(values, 2000, seed=0, scenes=scenes)
    assert np.allclose(means * 4, np.round(means * 4))
    # std of the mean of 4 draws ~ sqrt(1.25 / 4) = 0.56: the interval spans >= 1.5 m
    assert by_scene.high - by_scene.low >= 1.5
    assert by_scene.low <= 0.75 and by_scene.high >= 2.25


def test_paired_scene_level_uses_one_draw_for_both() -> None:
    # the variant is the reference plus 1 in scene "a" and plus 3 in scene "b" (equal
    # sizes): the difference lives between scenes only, d in {1 (aa), 2 (ab), 3 (bb)}
    rng = np.random.default_rng(5)
    reference = rng.normal(size=(2, 6))
    shift = np.array([1.0, 1.0, 1.0, 3.0, 3.0, 3.0])
    scenes = ["a", "a", "a", "b", "b", "b"]
    interval = paired_bootstrap(reference + shift, reference, 1000, seed=2, scenes=scenes)
    means = resample_means(shift[None, :], 1000, seed=2, scenes=scenes)
    assert set(np.round(means, 12)) == {1.0, 2.0, 3.0}
    assert interval.estimate == pytest.approx(2.0)
    assert (interval.low, interval.high) == pytest.approx((1.0, 3.0))
    assert interval.excludes_zero and interval.scenes == 2 and interval.seeds == 2


def test_scene_labels_must_match_the_samples() -> None:
    with pytest.raises(ValueError, match="one label per sample"):
        bootstrap_mean([1.0, 2.0, 3.0], 100, scenes=["a", "b"])
    with pytest.raises(ValueError, match="missing label"):
        bootstrap_mean([1.0, 2.0], 100, scenes=["a", None])
