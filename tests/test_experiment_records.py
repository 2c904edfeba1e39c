"""trajbench.eval.run_record: config.json / DONE written and read in one place, older files
still readable (flat training options, missing keys, unknown keys kept)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from trajbench.core.errors import DataError
from trajbench.eval.run_record import RunDone, RunRecord, is_finished, recorded_setting


def _record() -> RunRecord:
    return RunRecord(
        run={"shards": "/data", "k": 5, "training": {"max_agents": 8, "threads": None}},
        model={"name": "trajllm", "config": {"hidden": 32}, "backbone": "minilm",
               "trainable_parameters": 1234, "total_parameters": 5678},
        data={"train_samples_used": 16},
        training={"steps": 4},
        git_commit="abc",
        trajbench_version="0.1",
    )  # fmt: skip


def test_config_json_round_trips(tmp_path: Path) -> None:
    record = _record()
    record.write(tmp_path)
    text = json.loads((tmp_path / "config.json").read_text())
    assert set(text) == {"run", "model", "data", "training", "git_commit", "trajbench_version"}
    again = RunRecord.read(tmp_path)
    assert again == record and again.to_dict() == text
    assert again.trainable_parameters == 1234 and again.backbone == "minilm"
    assert again.model_config == {"hidden": 32}


def test_settings_are_found_in_run_then_in_run_training() -> None:
    record = _record()
    assert record.setting("k") == 5 and record.setting("max_agents") == 8
    assert record.setting("threads", 3) is None  # recorded as None: not the default
    assert record.setting("batch_size", 7) == 7
    with pytest.raises(DataError, match="records no 'batch_size'"):
        record.setting("batch_size")
    # an older record kept its training options flat in "run"
    assert recorded_setting({"run": {"max_agents": 16, "k": 10}}, "max_agents") == 16


def test_an_older_or_partial_record_is_read_and_keeps_its_keys(tmp_path: Path) -> None:
    legacy = {"run": {"val_split": "mini_val"}, "converged": True, "model": {"k": 5}}
    (tmp_path / "config.json").write_text(json.dumps(legacy))
    record = RunRecord.read(tmp_path)
    assert record.trainable_parameters is None and record.data == {}
    assert record.extra == {"converged": True}
    assert record.to_dict()["converged"] is True


def test_missing_or_broken_records_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="no config.json"):
        RunRecord.read(tmp_path)
    (tmp_path / "config.json").write_text('{"run": {"k": 5')
    with pytest.raises(DataError, match=r"config\.json: the run config is not valid JSON"):
        RunRecord.read(tmp_path)


def test_done_round_trips_and_reads_older_files(tmp_path: Path) -> None:
    assert RunDone.read(tmp_path) is None and not is_finished(tmp_path)
    done = RunDone(best_step=4, converged=False, selection_split=None, steps=4, final_step=4)
    done.write(tmp_path)
    assert is_finished(tmp_path) and RunDone.read(tmp_path) == done
    assert json.loads((tmp_path / "DONE").read_text())["best_step"] == 4
    (tmp_path / "DONE").write_text(json.dumps({"best_epoch": 2, "converged": True}))
    old = RunDone.read(tmp_path)
    assert old is not None and old.converged is True and old.best_step is None
    assert old.extra == {"best_epoch": 2}
    # a key recorded as null is told apart from one not recorded
    assert old.recorded == {"best_epoch", "converged"} and old.selection_split is None
    (tmp_path / "DONE").write_text(json.dumps({"selection_split": None, "recorded": 1}))
    null = RunDone.read(tmp_path)
    assert null is not None and "selection_split" in null.recorded
    assert null.to_dict()["recorded"] == 1 and "recorded" not in RunDone().to_dict()
