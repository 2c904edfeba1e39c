"""AV2 submissions end to end through the CLI, scored against av2's own functions.

``trajbench synth --format av2`` writes a root; its scenario files are rewritten on a
grid (positions on multiples of 1/64 m, headings on multiples of pi/2), so that the
shards' float32 agent-frame futures are exact and the shards' ground truth equals the
float64 one av2's ``load_argoverse_scenario_parquet`` reads. Then ``convert --source
av2`` (focal targets, and ``--targets scored``), ``evaluate --baseline`` at K = 6 and a
trained ``tiny`` run, ``export --format av2`` and ``score``: the scores equal av2's
``compute_ade`` / ``compute_fde`` / ``compute_is_missed_prediction`` /
``compute_brier_fde`` (and the world metrics) on the ground truth av2 read and the
predictions ``ChallengeSubmission.from_parquet`` read, to 1e-9. The test split (future
withheld) exports and is refused by ``score``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from trajbench.cli.app import app
from trajbench.eval.submission.export import run_files

submission_module = pytest.importorskip("av2.datasets.motion_forecasting.eval.submission")
av2_metrics = pytest.importorskip("av2.datasets.motion_forecasting.eval.metrics")
serialization = pytest.importorskip("av2.datasets.motion_forecasting.scenario_serialization")

TOL = 1e-9
K = 6


def cli(*args: str) -> tuple[int, str, str]:
    """``trajbench ARGS`` in this process: (exit code, stdout, stderr on one line)."""
    from contextlib import redirect_stderr, redirect_stdout
    from io import StringIO

    out, err = StringIO(), StringIO()
    saved = sys.argv
    sys.argv = ["trajbench", *args]
    try:
        with redirect_stdout(out), redirect_stderr(err):
            app()
        code = 0
    except SystemExit as done:
        code = done.code if isinstance(done.code, int) else 1
    finally:
        sys.argv = saved
    return code, out.getvalue(), " ".join(err.getvalue().split())


def ok(*args: str) -> str:
    code, out, err = cli(*args)
    assert code == 0, (args, err)
    return out


def _on_grid(root: Path) -> None:
    """Every scenario file's positions to multiples of 1/64 m, headings to multiples of
    pi/2 (see the module docstring); the other columns and all types unchanged."""
    for path in sorted(root.glob("*/*/scenario_*.parquet")):
        table = pq.read_table(path)
        for name in ("position_x", "position_y"):
            values = table.column(name).to_numpy()
            grid = pa.array(np.round(values * 64) / 64, table.schema.field(name).type)
            table = table.set_column(table.schema.get_field_index(name), name, grid)
        heading = table.column("heading").to_numpy()
        quarter = pa.array(
            np.round(heading / (np.pi / 2)) * (np.pi / 2), table.schema.field("heading").type
        )
        table = table.set_column(table.schema.get_field_index("heading"), "heading", quarter)
        pq.write_table(table, path)


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A synthetic AV2 root on the grid, converted twice (focal, scored targets)."""
    work = tmp_path_factory.mktemp("av2-cli")
    ok("synth", str(work / "root"), "--format", "av2", "--scenes", "10", "--seed", "4")
    _on_grid(work / "root")
    for targets in ("focal", "scored"):
        ok("convert", str(work / "root"), "--source", "av2", "--targets", targets,
           "--out", str(work / f"shards-{targets}"), "--no-progress")  # fmt: skip
    return work


def _truth_from_av2(root: Path, split: str) -> dict[tuple[str, str], np.ndarray]:
    """(scenario id, track id) -> [60, 2] future as av2's loader reads it."""
    futures = {}
    for path in sorted((root / split).glob("*/scenario_*.parquet")):
        scenario = serialization.load_argoverse_scenario_parquet(path)
        for track in scenario.tracks:
            states = [s for s in track.object_states if s.timestep >= 50]
            if len(states) == 60:
                futures[(scenario.scenario_id, track.track_id)] = np.array(
                    [s.position for s in states], np.float64
                )
    return futures


def _av2_scores(submission: Path, futures: dict) -> dict[str, float]:
    """av2's metric functions on what av2 read: the single-agent means over every
    submitted track, and the world metrics over scenarios."""
    read = submission_module.ChallengeSubmission.from_parquet(submission)
    single: dict[str, list[float]] = {"ade": [], "fde": [], "miss": [], "brier": []}
    world: dict[str, list[float]] = {"ade": [], "fde": [], "brier": [], "missed": [], "n": []}
    for s, (probs, tracks) in read.predictions.items():
        for t, forecast in tracks.items():
            gt = futures[(s, t)]
            fde = av2_metrics.compute_fde(forecast, gt)
            best = int(np.argmin(fde))
            single["ade"].append(av2_metrics.compute_ade(forecast, gt)[best])
            single["fde"].append(fde[best])
            single["miss"].append(av2_metrics.compute_is_missed_prediction(forecast, gt)[best])
            single["brier"].append(av2_metrics.compute_brier_fde(forecast, gt, probs)[best])
        forecasts = np.stack(list(tracks.values()))
        gts = np.stack([futures[(s, t)] for t in tracks])
        world_fde = av2_metrics.compute_world_fde(forecasts, gts)
        best = int(np.argmin(world_fde))
        world["fde"].append(world_fde[best])
        world["ade"].append(av2_metrics.compute_world_ade(forecasts, gts)[best])
        world["brier"].append(av2_metrics.compute_world_brier_fde(forecasts, gts, probs)[best])
        world["missed"].append(av2_metrics.compute_world_misses(forecasts, gts)[:, best].sum())
        world["n"].append(len(tracks))
    return {
        f"av2_minADE_{K}": float(np.mean(single["ade"])),
        f"av2_minFDE_{K}": float(np.mean(single["fde"])),
        f"av2_MR_{K}": float(np.mean(single["miss"])),
        f"av2_brier_minFDE_{K}": float(np.mean(single["brier"])),
        f"av2_world_minADE_{K}": float(np.mean(world["ade"])),
        f"av2_world_minFDE_{K}": float(np.mean(world["fde"])),
        f"av2_world_MR_{K}": float(np.sum(world["missed"]) / np.sum(world["n"])),
        f"av2_world_brier_minFDE_{K}": float(np.mean(world["brier"])),
    }


def _export_and_score(work: Path, run: Path, targets: str) -> tuple[dict, dict, Path]:
    shards = work / f"shards-{targets}"
    submission = run.with_suffix(".parquet")
    ok("export", "--run", str(run), "--split", "val", "--format", "av2", "--out", str(submission))
    scores = json.loads(ok("score", str(submission), "--shards", str(shards), "--split", "val"))
    evaluated = json.loads(run_files(run, "val")[1].read_text())
    return scores, evaluated, submission


@pytest.mark.parametrize("targets", ["focal", "scored"])
def test_baseline_submission_scores_as_av2(work: Path, targets: str) -> None:
    run = work / f"cv-{targets}"
    ok("evaluate", "--baseline", "constant_velocity", "--shards", str(work / f"shards-{targets}"),
       "--split", "val", "--out", str(run), "--k", str(K))  # fmt: skip
    scores, evaluated, submission = _export_and_score(work, run, targets)
    assert scores["task"] == ("single-agent" if targets == "focal" else "multi-agent")
    theirs = _av2_scores(submission, _truth_from_av2(work / "root", "val"))
    for name, value in theirs.items():
        assert abs(scores["metrics"][name] - value) < TOL, name
    # evaluate's own AV2 metrics, in the agent frame, agree (its probabilities are the
    # predictor's; the file's are renormalised float32 ones: brier to 1e-6)
    for name in ("av2_minADE", "av2_minFDE", "av2_MR"):
        assert abs(evaluated["metrics"][f"{name}_{K}"] - scores["metrics"][f"{name}_{K}"]) < TOL
    brier = f"av2_brier_minFDE_{K}"
    assert abs(evaluated["metrics"][brier] - scores["metrics"][brier]) < 1e-6
    assert scores["metrics"][f"av2_minFDE_{K}"] > 0.1  # a real comparison, not a copy
    assert "AV2" in scores["conventions"][f"av2_minADE_{K}"]


def test_trained_run_submission_scores_as_av2(work: Path) -> None:
    """Six distinct modes with distinct probabilities: the ranking matters."""
    shards, run = work / "shards-focal", work / "tiny"
    ok("train", "--shards", str(shards), "--out", str(run), "--k", str(K), "--steps", "2",
       "--batch-size", "4", "--threads", "1", "--max-agents", "8", "--max-lanes", "16",
       "--select-split", "none", "--eval-every", "2", "--quiet")  # fmt: skip
    evaluate_out = json.loads(ok("evaluate", "--run", str(run), "--split", "val"))
    assert f"av2_brier_minFDE_{K}" in evaluate_out["metrics"]
    scores, evaluated, submission = _export_and_score(work, run, "focal")
    read = submission_module.ChallengeSubmission.from_parquet(submission)
    probs = next(iter(read.predictions.values()))[0]
    assert len(set(probs.tolist())) == K
    theirs = _av2_scores(submission, _truth_from_av2(work / "root", "val"))
    for name, value in theirs.items():
        assert abs(scores["metrics"][name] - value) < TOL, name
    for name in ("av2_minADE", "av2_minFDE", "av2_MR"):
        assert abs(evaluated["metrics"][f"{name}_{K}"] - scores["metrics"][f"{name}_{K}"]) < TOL


def test_test_split_exports_and_score_refuses_it(work: Path) -> None:
    shards, run = work / "shards-focal", work / "cv-test"
    out = json.loads(
        ok(
            "evaluate",
            "--baseline",
            "constant_velocity",
            "--shards",
            str(shards),
            "--split",
            "test",
            "--out",
            str(run),
            "--k",
            str(K),
        )  # fmt: skip
    )
    assert out["metrics"] == {} and "no ground-truth future" in out["metrics_note"]
    submission = work / "test.parquet"
    ok("export", "--run", str(run), "--split", "test", "--format", "av2", "--out", str(submission))
    read = submission_module.ChallengeSubmission.from_parquet(submission)
    assert len(read.predictions) == len(list((work / "root" / "test").iterdir()))
    code, _, err = cli("score", str(submission), "--shards", str(shards), "--split", "test")
    assert code == 2 and err.startswith("error:") and "Traceback" not in err
    assert "has no ground truth" in err and "test" in err
