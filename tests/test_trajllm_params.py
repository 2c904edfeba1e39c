"""`trajbench params`: counts per variant, built from the architecture only."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from trajbench.cli import _app
from trajbench.cli.commands.params import count_variants
from trajllm import preset

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_counts_are_consistent_across_variants() -> None:
    config = preset("tiny")
    rows, label = count_variants(config)
    by = {row["variant"]: row for row in rows}
    assert set(by) == {"full", "no_llm", "no_lora", "no_lane"}
    assert "minilm" in label and "pretrained" in label
    assert by["no_llm"]["trainable"] == by["no_llm"]["total"], "nothing frozen without the LLM"
    lora = 2 * 2 * 2 * config.lora_rank * 384  # 2 layers x (Q, K) x (A + B) x r x 384
    assert by["full"]["trainable"] - by["no_lora"]["trainable"] == lora
    assert by["full"]["modules"]["lora"] == lora
    assert by["full"]["total"] - by["no_lora"]["total"] == lora
    assert "lane" not in by["no_lane"]["modules"] and "lora" not in by["no_lora"]["modules"]
    assert by["full"]["trainable"] == sum(by["full"]["modules"].values())
    assert by["full"]["paper_trainable_M"] == 7.72 and by["no_lora"]["paper_trainable_M"] is None


def test_cli_json_and_explicit_missing_gpt2_path(tmp_path) -> None:
    runner = CliRunner()
    result = runner.invoke(_app, ["params", "--preset", "tiny", "--k", "10", "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.output)
    assert payload["k"] == 10 and len(payload["variants"]) == 4
    missing = tmp_path / "gpt2"
    result = runner.invoke(
        _app, ["params", "--preset", "tiny", "--backbone", "gpt2", "--backbone-path", str(missing)]
    )
    assert result.exit_code != 0
    assert "WeightsUnavailableError" in repr(result.exception)
