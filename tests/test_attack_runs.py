"""Run folders as evaluation input: an edited config.json is checked against the
checkpoint's own model and by schema (10), and a checkpoint or config.json that cannot be
right is one line with exit 2, never a traceback or NaN metrics (2).

One tiny Traj-LLM run (2 steps) is trained once; each case copies it, makes one edit and
runs ``trajbench evaluate`` on the copy: exit 2, one ``error:`` line naming the file and
the field, and the run folder exactly as it was (nothing written, nothing removed).
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch
from attack_fixtures import Sandbox, refused, run_cli
from split_fixtures import write_split_folder

from trajbench.harness.experiment import RunConfig, train

pytestmark = pytest.mark.usefixtures("one_torch_thread")

Edit = Callable[[dict[str, Any]], Any]


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished tiny run: 16 train / 8 selection / 8 report samples, 2 steps of 8."""
    shards = write_split_folder(tmp_path_factory.mktemp("shards"))
    config = RunConfig.from_dict(
        dict(
            shards=str(shards),
            out=str(tmp_path_factory.mktemp("runs") / "tiny"),
            steps=2,
            batch_size=8,
            eval_every=1,
            max_agents=8,
            max_lanes=16,
            threads=1,
        )
    )
    return train(config, progress=False)


def _copy(trained: Path, tmp_path: Path) -> Path:
    run = tmp_path / "run"
    shutil.copytree(trained, run)
    return run


def _edit_config(run: Path, edit: Edit) -> None:
    record = json.loads((run / "config.json").read_text())
    edit(record)
    (run / "config.json").write_text(json.dumps(record))


def _edit_checkpoint(run: Path, edit: Callable[[dict[str, Any]], Any]) -> None:
    path = run / "checkpoints" / "best.pt"
    payload = torch.load(path, weights_only=True)
    torch.save(edit(payload), path)


def _files(folder: Path) -> dict[str, tuple[int, bytes]]:
    """Every file under ``folder`` with its size and bytes."""
    return {
        str(p.relative_to(folder)): (p.stat().st_size, p.read_bytes())
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _refused_untouched(
    run: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    *needles: str,
) -> str:
    """``evaluate`` on ``run`` is refused (exit 2, one line with the needles) and writes
    nothing: no file in the run folder changes, none appears anywhere under tmp_path."""
    before = _files(run)
    sandbox = Sandbox(tmp_path, monkeypatch)
    err = refused(
        ["evaluate", "--run", str(run), "--split", "mini_val"], monkeypatch, capsys, *needles
    )
    sandbox.check()
    assert _files(run) == before
    assert not list(run.glob("metrics_*")) and not list(run.glob("predictions_*"))
    return err


def _set(path: str, value: Any) -> Edit:
    """Set ``record[a][b]...`` for ``path`` = ``"a.b..."``."""
    *parents, last = path.split(".")

    def edit(record: dict[str, Any]) -> None:
        target = record
        for key in parents:
            target = target[key]
        target[last] = value

    return edit


def _both(*edits: Edit) -> Edit:
    def edit(record: dict[str, Any]) -> None:
        for one in edits:
            one(record)

    return edit


def test_an_untouched_run_evaluates(
    trained: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: Any
) -> None:
    """The control: the same copy without an edit evaluates to finite metrics."""
    run = _copy(trained, tmp_path)
    code, err = run_cli(["evaluate", "--run", str(run), "--split", "mini_val"], monkeypatch, capsys)
    assert code == 0, err
    (written,) = run.glob("metrics_mini_val*.json")
    metrics = json.loads(written.read_text())
    assert (metrics["provenance"]["variant"], metrics["provenance"]["preset"]) == ("full", "tiny")
    assert metrics["caps"] == {"max_agents": 8, "max_lanes": 16}
    assert all(math.isfinite(v) for v in metrics["metrics"].values())


# ---------------------------------------------------------- 10: edited run folders


MISMATCHES = {
    # an edited variant and preset would label the full tiny model w/o LLM / paper
    "variant-and-preset": (
        _both(_set("run.variant", "no_llm"), _set("run.training.preset", "paper")),
        ("run.variant", "run.training.preset"),
    ),
    "variant-only": (_set("run.variant", "no_lane"), ("run.variant", "variant")),
    "preset-only": (_set("run.training.preset", "small"), ("run.training.preset", "hidden")),
    "k": (_set("run.k", 6), ("run.k", "num_modes")),
    "seed": (_set("run.seed", 7), ("run.seed",)),
    "model": (_set("run.model", "lstm"), ("run.model", "'trajllm'")),
    "model-name": (_set("model.name", "lstm"), ("model.name",)),
    "stored-model-config": (_set("model.config.hidden", 64), ("model.config.hidden",)),
    "backbone-label": (_set("model.backbone", "gpt2 (pretrained)"), ("model.backbone",)),
    "model-option": (
        _set("run.training.model_options", {"mode_target": "soft"}),
        ("run.training.model_options", "mode_target"),
    ),
}


@pytest.mark.parametrize("case", sorted(MISMATCHES))
def test_config_that_disagrees_with_the_checkpoint_is_refused(
    case: str, trained: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: Any
) -> None:
    edit, needles = MISMATCHES[case]
    run = _copy(trained, tmp_path)
    _edit_config(run, edit)
    _refused_untouched(run, tmp_path, monkeypatch, capsys, "config.json", *needles)


OUT_OF_SCHEMA = {
    # a negative cap would be written into the metrics' caps
    "negative-max-agents": (_set("run.training.max_agents", -5), "run.training.max_agents"),
    "zero-max-lanes": (_set("run.training.max_lanes", 0), "run.training.max_lanes"),
    "text-max-lanes": (_set("run.training.max_lanes", "16"), "run.training.max_lanes"),
    "boolean-cap": (_set("run.training.max_agents", True), "run.training.max_agents"),
    "unknown-preset": (_set("run.training.preset", "huge"), "run.training.preset"),
    "unknown-variant": (_set("run.variant", "no_brain"), "run.variant"),
    "unknown-model": (_set("run.model", "transformer"), "transformer"),
    "fraction-above-one": (_set("run.fraction", 2.0), "run.fraction"),
    "top-c-zero": (_set("run.top_c", 0), "run.top_c"),
    "fractional-k": (_set("run.k", 2.5), "run.k"),
    "seed-too-large": (_set("run.seed", 2**32), "run.seed"),
    "lr-infinite": (_set("run.training.lr", 1e999), "run.training.lr"),
    "unknown-schedule": (_set("run.training.lr_schedule", "linear"), "run.training.lr_schedule"),
    "compile-text": (_set("run.training.compile", "yes"), "run.training.compile"),
    "training-text": (_set("run.training", "fast"), "run.training"),
    "unknown-key": (_set("run.colour", "red"), "colour"),
    "backbone-missing": (lambda r: r["model"].pop("backbone"), "model.backbone"),
}


@pytest.mark.parametrize("case", sorted(OUT_OF_SCHEMA))
def test_config_values_out_of_schema_are_refused(
    case: str, trained: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: Any
) -> None:
    edit, needle = OUT_OF_SCHEMA[case]
    run = _copy(trained, tmp_path)
    _edit_config(run, edit)
    _refused_untouched(run, tmp_path, monkeypatch, capsys, "config.json", needle)


# ------------------------------------- 2: tracebacks on the evaluate path


def _nan_weights(payload: dict[str, Any]) -> dict[str, Any]:
    payload["model"] = {
        n: torch.full_like(t, math.nan) if t.is_floating_point() else t
        for n, t in payload["model"].items()
    }
    return payload


def _one_infinite(payload: dict[str, Any]) -> dict[str, Any]:
    name = sorted(n for n, t in payload["model"].items() if t.is_floating_point())[-1]
    payload["model"][name].view(-1)[0] = math.inf
    return payload


def _without(key: str) -> Callable[[dict[str, Any]], dict[str, Any]]:
    def edit(payload: dict[str, Any]) -> dict[str, Any]:
        payload.pop(key)
        return payload

    return edit


CHECKPOINTS: dict[str, tuple[Callable[[dict[str, Any]], Any], tuple[str, ...]]] = {
    # a checkpoint that is a list, and one whose weights are all NaN
    "a-list": (lambda payload: [payload], ("best.pt", "list")),
    "all-nan": (_nan_weights, ("best.pt", "not finite")),
    "one-infinite": (_one_infinite, ("best.pt", "not finite", "1 of")),
    "a-tensor": (lambda payload: torch.zeros(3), ("best.pt", "Tensor")),
    "no-model-config": (_without("model_config"), ("best.pt", "model_config")),
    "weights-not-a-dict": (lambda p: {**p, "model": [1, 2]}, ("best.pt", "'model'")),
    "text-epoch": (lambda p: {**p, "epoch": "one"}, ("best.pt", "'epoch'")),
}


@pytest.mark.parametrize("case", sorted(CHECKPOINTS))
def test_checkpoint_that_cannot_be_right_is_refused(
    case: str, trained: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: Any
) -> None:
    edit, needles = CHECKPOINTS[case]
    run = _copy(trained, tmp_path)
    _edit_checkpoint(run, edit)
    _refused_untouched(run, tmp_path, monkeypatch, capsys, *needles)


CONFIG_TYPES = {
    # a string seed and threads = 0 in config.json
    "string-seed": (_set("run.seed", "0"), "run.seed"),
    "zero-threads": (_set("run.training.threads", 0), "run.training.threads"),
    "negative-seed": (_set("run.seed", -1), "run.seed"),
    "float-threads": (_set("run.training.threads", 1.5), "run.training.threads"),
    "list-batch-size": (_set("run.training.batch_size", [8]), "run.training.batch_size"),
}


@pytest.mark.parametrize("case", sorted(CONFIG_TYPES))
def test_config_of_the_wrong_type_is_one_line(
    case: str, trained: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: Any
) -> None:
    edit, needle = CONFIG_TYPES[case]
    run = _copy(trained, tmp_path)
    _edit_config(run, edit)
    _refused_untouched(run, tmp_path, monkeypatch, capsys, "config.json", needle)


def test_regress_workdir_reused_by_a_second_run(tmp_path: Path) -> None:
    """The second ``regress --workdir W`` finds W's data and reuses it (it never asks for a
    flag regress does not have); data of other settings in W is refused naming the fix."""
    from trajbench.core.errors import ConfigError
    from trajbench.harness import regress

    config = regress.RegressConfig()
    first = regress.make_data(config, tmp_path, reuse=True)
    shards = sorted(p.relative_to(first) for p in first.rglob("shard-*.parquet"))
    again = regress.make_data(config, tmp_path, reuse=True)
    assert again == first
    assert sorted(p.relative_to(again) for p in again.rglob("shard-*.parquet")) == shards
    other = regress.RegressConfig(synth_seed=1)
    with pytest.raises(ConfigError) as error:
        regress.make_data(other, tmp_path, reuse=True)
    assert "--overwrite" not in str(error.value)
