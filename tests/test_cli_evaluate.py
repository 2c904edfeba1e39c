"""`trajbench evaluate`: one set of files per checkpoint (best and last side by side,
neither replacing the other), the checkpoint and its step on the console."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from split_fixtures import write_split_folder

from trajbench.harness import experiment
from trajbench.harness.options import TrainingOptions

PLUGIN = "plugin_model.model:build"


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("data")
    shards = write_split_folder(root / "shards", with_maps=False)  # a selection split too
    training = TrainingOptions(
        steps=6, batch_size=4, eval_every=2, max_agents=8, max_lanes=16, threads=1, lr=0.05
    )
    config = experiment.RunConfig(
        str(shards), str(root / "run"), model=PLUGIN, k=3, training=training
    )
    return experiment.train(config, progress=False)


def _evaluate(
    run: Path, checkpoint: str, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> tuple[dict[str, object], str]:
    from trajbench import cli

    argv = ["trajbench", "evaluate", "--run", str(run), "--split", "mini_val"]
    monkeypatch.setattr(sys, "argv", [*argv, "--checkpoint", checkpoint, "--threads", "1"])
    with pytest.raises(SystemExit) as exit_info:
        cli.app()
    assert exit_info.value.code in (None, 0)
    captured = capsys.readouterr()
    return json.loads(captured.out), captured.err


def test_best_and_last_are_written_side_by_side_and_named_on_the_console(
    run: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    best_step = json.loads((run / "metrics.json").read_text())["best_step"]
    best, best_err = _evaluate(run, "best", capsys, monkeypatch)
    last, last_err = _evaluate(run, "last", capsys, monkeypatch)
    assert best["checkpoint"] == "best" and best["checkpoint_step"] == best_step
    assert last["checkpoint"] == "last" and last["checkpoint_step"] == 6
    assert f"checkpoint best (step {best_step}) on mini_val, 8 samples" in best_err
    assert "checkpoint last (step 6)" in last_err and "metrics_mini_val_last.json" in last_err
    for name in ("best", "last"):
        for stem in ("metrics_mini_val_{}.json", "predictions_mini_val_{}.parquet",
                     "per_sample_mini_val_{}.parquet"):  # fmt: skip
            assert (run / stem.format(name)).is_file()
    assert not (run / "metrics_mini_val.json").exists()
    # each file holds its own checkpoint's evaluation: the last one did not replace the best
    on_disk = json.loads((run / "metrics_mini_val_best.json").read_text())
    assert on_disk["provenance"]["checkpoint"] == "best"
    assert on_disk["provenance"]["checkpoint_step"] == best_step
    assert on_disk["metrics"] == best["metrics"]
    assert (
        json.loads((run / "metrics_mini_val_last.json").read_text())["metrics"] == last["metrics"]
    )
    assert on_disk["per_sample_file"] == "per_sample_mini_val_best.parquet"


def test_a_checkpoint_path_names_its_files_by_the_file_stem(
    run: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    path = run / "checkpoints" / "last.pt"
    copy = run / "checkpoints" / "step 6.pt"
    copy.write_bytes(path.read_bytes())
    result, _ = _evaluate(run, str(copy), capsys, monkeypatch)
    assert result["checkpoint_step"] == 6
    assert (run / "metrics_mini_val_step-6.json").is_file()
