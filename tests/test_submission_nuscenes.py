"""nuScenes challenge JSON: export, the devkit's own reader and scorer, `trajbench score`.

Shards from a nuScenes-format dataroot (``trajbench.converters.synthetic``, converted by
``trajbench convert``), a baseline evaluated into run files (``evaluate --baseline``),
exported as challenge JSON (``export``): every record deserialises with the devkit's
``Prediction``, and the devkit's ``compute_metrics`` gives the same minADE, minFDE and
miss rate as ``trajbench score`` and ``trajbench evaluate``, to 1e-9.

Why the dataroot is quantised: shards store agent-frame futures as float32, so against
arbitrary coordinates the shards' ground truth differs from the devkit's (float64 from
the JSON tables) by about 1e-6 m. Here every translation is a multiple of 1/64 m and
every yaw a multiple of pi/2, so the agent-frame futures are exact in float32 and both
sides score against the same ground truth; what remains is float64 rounding.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("nuscenes")

from nuscenes import NuScenes  # noqa: E402
from nuscenes.eval.prediction import config as devkit_config  # noqa: E402
from nuscenes.eval.prediction.compute_metrics import compute_metrics  # noqa: E402
from nuscenes.eval.prediction.data_classes import Prediction  # noqa: E402
from nuscenes.prediction import PredictHelper  # noqa: E402

from trajbench.cli.app import app  # noqa: E402
from trajbench.converters.synthetic import SynthConfig, write_dataroot  # noqa: E402
from trajbench.eval.submission import (  # noqa: E402
    GroundTruth,
    export_arrays,
    read_predictions,
    score_file,
)

TOL = 1e-9
SPLIT = "val"
K = 5


def _quantise(root: Path) -> None:
    """Translations to multiples of 1/64 m, yaws to multiples of pi/2 (see the docstring)."""
    path = root / "v1.0-trainval" / "sample_annotation.json"
    records = json.loads(path.read_text())
    for record in records:
        record["translation"] = [round(v * 64) / 64 for v in record["translation"]]
        w, x, y, z = record["rotation"]
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        quarter = round(yaw / (math.pi / 2)) % 4
        record["rotation"] = [
            math.cos(quarter * math.pi / 4),
            0.0,
            0.0,
            math.sin(quarter * math.pi / 4),
        ]
    path.write_text(json.dumps(records))


def _cli(args: list[str], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]):
    monkeypatch.setattr(sys, "argv", ["trajbench", *args])
    capsys.readouterr()
    try:
        app()
        code = 0
    except SystemExit as done:
        code = done.code if isinstance(done.code, int) else 1
    captured = capsys.readouterr()
    return code, captured.out, " ".join(captured.err.split())


@pytest.fixture(scope="module")
def dataroot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = write_dataroot(tmp_path_factory.mktemp("quantised-root"), SynthConfig(scenes=2, seed=3))
    _quantise(root)
    return root


@pytest.fixture(scope="module")
def helper(dataroot: Path) -> PredictHelper:
    return PredictHelper(NuScenes("v1.0-trainval", dataroot=str(dataroot), verbose=False))


@pytest.fixture(scope="module")
def devkit(helper: PredictHelper):
    """The devkit's predict_2020_icra config without OffRoadRate (it rasterises whole
    city maps at 10 px/m; the off-road rate is compared elsewhere)."""
    path = Path(devkit_config.__file__).parent / "configs" / "predict_2020_icra.json"
    content = json.loads(path.read_text())
    content["metrics"] = [m for m in content["metrics"] if m["name"] != "OffRoadRate"]
    config = devkit_config.PredictionConfig.deserialize(content, helper)

    def score(records: list[dict]) -> dict[str, list[float]]:
        result = compute_metrics(records, helper, config)
        return {name: values["RowMean"] for name, values in result.items()}

    return score


@pytest.fixture(scope="module", params=["agent", "translate"])
def evaluated(request, dataroot: Path, tmp_path_factory: pytest.TempPathFactory):
    """(shards, baseline run folder, challenge JSON), all through the CLI."""
    work = tmp_path_factory.mktemp(f"nusc-{request.param}")
    shards, run, submission = work / "shards", work / "cv", work / "cv.json"
    mp = pytest.MonkeyPatch()
    try:
        for args in (
            ["convert", str(dataroot), "--out", str(shards), "--split", SPLIT,
             "--frame", request.param, "--no-progress"],
            ["evaluate", "--baseline", "constant_velocity", "--shards", str(shards),
             "--split", SPLIT, "--out", str(run), "--k", str(K)],
            ["export", "--run", str(run), "--split", SPLIT, "--format", "nuscenes",
             "--out", str(submission)],
        ):  # fmt: skip
            mp.setattr(sys, "argv", ["trajbench", *args])
            try:
                app()
            except SystemExit as done:
                assert done.code in (0, None), args
    finally:
        mp.undo()
    return shards, run, submission


def test_every_record_deserialises_with_the_devkit(evaluated) -> None:
    shards, _, submission = evaluated
    records = json.loads(submission.read_text())
    truth = GroundTruth.from_shards(shards, SPLIT)
    assert len(records) == len(truth) > 10
    for record in records:
        prediction = Prediction.deserialize(record)
        assert prediction.prediction.shape == (K, 12, 2)
        assert prediction.probabilities.shape == (K,)
    assert {(r["instance"], r["sample"]) for r in records} == set(
        zip(truth.instance, truth.sample, strict=True)
    )


def test_devkit_score_and_evaluate_agree(evaluated, devkit, monkeypatch, capsys) -> None:
    shards, run, submission = evaluated
    theirs = devkit(json.loads(submission.read_text()))
    code, out, err = _cli(
        ["score", str(submission), "--shards", str(shards), "--split", SPLIT], monkeypatch, capsys
    )
    assert code == 0, err
    ours = json.loads(out)["metrics"]
    evaluated_metrics = json.loads((run / f"metrics_{SPLIT}.json").read_text())["metrics"]
    for position, k in enumerate((1, 5)):
        for devkit_name, name in (
            ("MinADEK", "minADE"),
            ("MinFDEK", "minFDE"),
            ("MissRateTopK_2", "MR_nuscenes"),
        ):
            assert abs(ours[f"{name}_{k}"] - theirs[devkit_name][position]) < TOL, (name, k)
            assert abs(evaluated_metrics[f"{name}_{k}"] - theirs[devkit_name][position]) < TOL
    # a real comparison: the baseline is not perfect (on this scene constant velocity
    # misses the 2 m bound on every sample, as it does on most real ones; the miss rate
    # strictly between 0 and 1 is compared in test_distinct_modes_score_as_the_devkit)
    assert 0.1 < ours["minADE_1"]


def test_distinct_modes_score_as_the_devkit(evaluated, devkit, tmp_path: Path) -> None:
    """Eight modes with distinct probabilities around the baseline's path: the ranking
    and the top-k choice matter, at every k of the devkit's config."""
    shards, run, _ = evaluated
    truth = GroundTruth.from_shards(shards, SPLIT)
    ids, traj, _ = read_predictions(run / f"predictions_{SPLIT}.parquet")
    assert ids == truth.sample_id
    rng = np.random.default_rng(0)
    steps = np.arange(1, 13)[None, None, :, None] / 12
    modes = traj[:, :1] + rng.normal(0.0, 3.0, (len(ids), 11, 1, 2)) * steps
    # every other sample gets one mode within 0.5 m of the truth: a hit once that mode is
    # among the top k, so the miss rates are neither 0 nor 1
    near = np.arange(0, len(ids), 2)
    modes[near, 7] = truth.future[near] + 0.5 * steps[0, 0] * np.array([0.6, 0.8])
    probs = rng.dirichlet(np.ones(11), size=len(ids))
    path = tmp_path / "modes.json"
    export_arrays("nuscenes", path, truth, modes, probs)
    theirs = devkit(json.loads(path.read_text()))
    ours = score_file(path, shards, SPLIT)["metrics"]
    for position, k in enumerate((1, 5, 10)):
        assert abs(ours[f"minADE_{k}"] - theirs["MinADEK"][position]) < TOL
        assert abs(ours[f"minFDE_{k}"] - theirs["MinFDEK"][position]) < TOL
        assert abs(ours[f"MR_nuscenes_{k}"] - theirs["MissRateTopK_2"][position]) < TOL
    assert ours["minADE_10"] < ours["minADE_1"]
    assert 0.0 < ours["MR_nuscenes_10"] < ours["MR_nuscenes_1"] <= 1.0
    assert ours["MR_nuscenes_10"] < 1.0 - 0.4 * len(near) / len(ids)


def test_a_trained_run_exports_and_scores_as_the_devkit(dataroot, devkit, tmp_path) -> None:
    """A Traj-LLM ``tiny`` run trained two steps through the CLI: distinct modes with
    distinct probabilities; its export scores as the devkit, ``score`` and ``evaluate``.
    (The dataroot has one split: the run trains on it; the point is the file, not a score.)"""
    shards, run, submission = tmp_path / "shards", tmp_path / "tiny", tmp_path / "tiny.json"
    mp = pytest.MonkeyPatch()
    try:
        for args in (
            ["convert", str(dataroot), "--out", str(shards), "--split", SPLIT, "--no-progress"],
            ["train", "--shards", str(shards), "--out", str(run), "--k", str(K),
             "--steps", "2", "--batch-size", "4", "--threads", "1", "--max-agents", "8",
             "--max-lanes", "16", "--select-split", "none", "--eval-every", "2",
             "--train-split", SPLIT, "--report-split", SPLIT, "--quiet"],
            ["evaluate", "--run", str(run), "--split", SPLIT],
            ["export", "--run", str(run), "--split", SPLIT, "--format", "nuscenes",
             "--out", str(submission)],
        ):  # fmt: skip
            mp.setattr(sys, "argv", ["trajbench", *args])
            try:
                app()
            except SystemExit as done:
                assert done.code in (0, None), args
    finally:
        mp.undo()
    records = json.loads(submission.read_text())
    assert all(len(set(r["probabilities"])) == K for r in records)
    theirs = devkit(records)
    ours = score_file(submission, shards, SPLIT)["metrics"]
    evaluated_metrics = json.loads((run / f"metrics_{SPLIT}_best.json").read_text())["metrics"]
    for position, k in enumerate((1, 5)):
        for devkit_name, name in (
            ("MinADEK", "minADE"),
            ("MinFDEK", "minFDE"),
            ("MissRateTopK_2", "MR_nuscenes"),
        ):
            assert abs(ours[f"{name}_{k}"] - theirs[devkit_name][position]) < TOL, (name, k)
            assert abs(evaluated_metrics[f"{name}_{k}"] - theirs[devkit_name][position]) < TOL
    assert ours["minADE_5"] < ours["minADE_1"]
