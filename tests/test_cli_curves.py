"""`trajbench curves` and the TensorBoard events: the numbers of metrics.csv, plotted and
logged per evaluation."""

from __future__ import annotations

import sys
import types
from pathlib import Path
from typing import Any

import pytest
from shard_fixtures import write_shard_folder

from trajbench.core.errors import DataError
from trajbench.harness import experiment
from trajbench.harness.experiment import events
from trajbench.harness.options import TrainingOptions
from trajbench.report.curves import read_curve, selection_column


class FakeWriter:
    """Stands in for torch.utils.tensorboard.SummaryWriter: records every scalar."""

    written: list[tuple[str, float, int]] = []

    def __init__(self, log_dir: str) -> None:
        self.log_dir = log_dir

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        FakeWriter.written.append((tag, value, step))

    def flush(self) -> None: ...

    def close(self) -> None: ...


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_shard_folder(
        tmp_path_factory.mktemp("data") / "shards", {"mini_train": 8, "mini_val": 4}
    )


def _train(shards: Path, out: Path, seed: int) -> Path:
    training = TrainingOptions(
        steps=4, batch_size=4, eval_every=2, max_agents=8, max_lanes=16, threads=1
    )
    config = experiment.RunConfig(
        str(shards), str(out), model="plugin_model.model:build", k=3, seed=seed, training=training
    )
    return experiment.train(config, progress=False)


def test_each_evaluation_is_logged_as_tensorboard_scalars(
    shards: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    module = types.ModuleType("torch.utils.tensorboard")
    module.SummaryWriter = FakeWriter  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", module)
    monkeypatch.setattr(events, "tensorboard_available", lambda: True)
    FakeWriter.written = []
    run = _train(shards, tmp_path / "run", 0)
    curve = read_curve(run)
    logged = {(tag, step): value for tag, value, step in FakeWriter.written}
    assert curve["step"] == [2.0, 4.0]
    for i, step in enumerate((2, 4)):
        assert logged[("train/total", step)] == pytest.approx(curve["train_total"][i])
        assert logged[("lr", step)] == pytest.approx(curve["lr"][i])


def test_without_tensorboard_nothing_is_written(
    shards: Path, tmp_path: Path, monkeypatch: Any
) -> None:
    monkeypatch.setattr(events, "tensorboard_available", lambda: False)
    run = _train(shards, tmp_path / "run", 0)
    assert not (run / events.EVENTS_DIR).exists() and (run / "metrics.csv").is_file()


def test_curves_plots_several_runs(
    shards: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: Any
) -> None:
    from trajbench import cli

    monkeypatch.setattr(events, "tensorboard_available", lambda: False)
    runs = [_train(shards, tmp_path / f"run{s}", s) for s in (0, 1)]
    argv = ["trajbench", "curves", *map(str, runs), "--out", str(tmp_path / "fig")]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as exit_info:
        cli.app()
    assert exit_info.value.code in (None, 0)
    assert sorted(p.name for p in (tmp_path / "fig").iterdir()) == ["curves.pdf", "curves.png"]
    assert selection_column(["step", "select_minADE_1", "select_minADE_10", "select_minADE_5"]) == (
        "select_minADE_10"
    )
    with pytest.raises(DataError, match="is .* a run folder"):
        read_curve(tmp_path)
