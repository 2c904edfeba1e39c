"""Progress you can follow in a log file: with the output sent to a file, training,
sweeps and conversions print one line per run start, evaluation and end, with elapsed
time and ETA; --quiet prints none."""

from __future__ import annotations

import io
import re
import sys
from pathlib import Path

import pytest
from rich.console import Console
from shard_fixtures import write_shard_folder
from test_sweep import FakeRunner, _settings

from trajbench.core.progress import ProgressLog, clock_text, is_terminal
from trajbench.harness import sweep

PLUGIN = "plugin_model.model:build"


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_progress_lines_carry_elapsed_time_and_eta() -> None:
    clock, out = FakeClock(), io.StringIO()
    log = ProgressLog("train run", 40, "steps", stream=out, clock=clock)
    log.line("start", done=0)
    clock.now += 30.0  # 10 of 40 steps in 30 s: 3 s a step, 30 steps left -> 90 s
    log.line("train loss 1.5", done=10)
    clock.now += 3630.0
    log.line("end", done=40)
    assert out.getvalue().splitlines() == [
        "train run 0/40 steps: start (elapsed 0:00:00)",
        "train run 10/40 steps: train loss 1.5 (elapsed 0:00:30, ETA 0:01:30)",
        "train run 40/40 steps: end (elapsed 1:01:00, ETA 0:00:00)",
    ]
    # a resumed run counts its pace from the steps it does itself: 5 steps in 10 s, 15 left
    resumed = ProgressLog("train run", 40, "steps", stream=out, clock=clock, done=20)
    clock.now += 10.0
    assert resumed.eta_seconds(25) == pytest.approx(30.0)
    assert clock_text(59.9) == "0:00:59" and is_terminal(io.StringIO()) is False


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_shard_folder(
        tmp_path_factory.mktemp("data") / "shards", {"mini_train": 16, "mini_val": 8}
    )


def _train_into_file(shards: Path, out: Path, log: Path, *extra: str) -> str:
    from trajbench import cli

    argv = ["trajbench", "train", "--shards", str(shards), "--out", str(out), "--model", PLUGIN]
    argv += ["--k", "3", "--steps", "4", "--eval-every", "2", "--batch-size", "4"]
    argv += ["--max-agents", "8", "--max-lanes", "16", "--threads", "1", *extra]
    with log.open("w") as stream, pytest.MonkeyPatch.context() as patch:
        patch.setattr(sys, "argv", argv)
        patch.setattr(sys, "stderr", stream)
        patch.setattr(sys, "stdout", stream)
        with pytest.raises(SystemExit) as exit_info:
            cli.app()
    assert exit_info.value.code in (None, 0)
    return log.read_text()


def test_train_prints_start_evaluation_and_end_lines_into_a_file(
    shards: Path, tmp_path: Path
) -> None:
    text = _train_into_file(shards, tmp_path / "run", tmp_path / "train.log")
    lines = [line for line in text.splitlines() if line.startswith("train run ")]
    assert len(lines) == 4, text
    assert re.fullmatch(
        r"train run 0/4 steps: start \(.*K=3.*16 training samples\) \(elapsed .*\)", lines[0]
    )
    assert lines[1].startswith("train run 2/4 steps: train loss ")
    assert lines[2].startswith("train run 4/4 steps: train loss ")
    assert ", ETA " in lines[1] and "end, done, reported step 4" in lines[3]
    assert "━" not in text  # no progress bar drawn into the file
    assert text.rstrip().endswith(str(tmp_path / "run"))  # the run directory, printed last


def test_quiet_prints_no_progress(shards: Path, tmp_path: Path) -> None:
    text = _train_into_file(shards, tmp_path / "run", tmp_path / "train.log", "--quiet")
    assert text.strip() == str(tmp_path / "run")


def test_a_sweep_prints_a_line_when_each_run_starts_and_ends(
    shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    settings = _settings(
        shards,
        tmp_path,
        seeds=(0, 1),
        progress=True,
        train_split="mini_train",
        report_split="mini_val",
    )
    specs = [sweep.RunSpec("trajllm", "full", 5, 1.0, s) for s in (0, 1)]
    file = io.StringIO()
    sweep.execute_runs(specs, settings, FakeRunner(), Console(file=file))
    lines = capsys.readouterr().err.splitlines()
    names = [sweep.run_name(spec, settings) for spec in specs]
    assert lines[0].startswith(f"sweep 0/2 runs: 2 runs into {settings.runs_dir()}, 1 at a time")
    assert lines[1].startswith(f"sweep 0/2 runs: start {names[0]} (elapsed ")
    assert re.match(
        rf"sweep 1/2 runs: end {names[0]} \(trained, minADE_5 1\.0+\) \(elapsed .*, ETA ", lines[2]
    )
    assert lines[3].startswith(f"sweep 1/2 runs: start {names[1]}")
    assert lines[4].startswith(f"sweep 2/2 runs: end {names[1]} (trained, minADE_5 1.01")
    assert len(lines) == 5 and file.getvalue() == ""  # no bar on a console that is a file
