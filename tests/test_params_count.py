"""`trajbench params` counts from the backbone's config.json: equal to the built model's.

The counting model (:mod:`trajbench.cli.commands.params_count`) replaces the frozen
backbone by meta-device parameters of the Hugging Face names and shapes; every other
module is the model's own. These tests build both for every variant and compare each
parameter's name, shape and trainable flag, so the counts ``params`` prints are the
instantiated model's by construction and by check.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fresh_interpreter import run_script

from trajbench.cli.commands.params import count_variants, module_breakdown
from trajbench.cli.commands.params_count import counting_model
from trajbench.core.errors import ConfigError
from trajllm import build_model, count_parameters, count_trainable_parameters, preset
from trajllm.config import VARIANTS, with_variant

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _signature(model: object) -> list[tuple[str, tuple[int, ...], bool]]:
    return [(n, tuple(p.shape), p.requires_grad) for n, p in model.named_parameters()]  # type: ignore[attr-defined]


def _assert_same_parameters(config: object) -> None:
    for variant in VARIANTS:
        cfg = with_variant(config, variant)  # type: ignore[arg-type]
        built, counted = build_model(cfg), counting_model(cfg)
        assert _signature(counted) == _signature(built), variant
        assert count_parameters(counted) == count_parameters(built), variant
        assert count_trainable_parameters(counted) == count_trainable_parameters(built)
        assert module_breakdown(counted) == module_breakdown(built), variant
        backbone = [
            p for n, p in counted.named_parameters() if ".backbone." in n and not p.requires_grad
        ]
        assert all(p.is_meta for p in backbone), "the frozen stand-in holds no weights"
        assert bool(backbone) == cfg.uses_llm


def test_minilm_counts_equal_the_built_model_for_every_variant() -> None:
    _assert_same_parameters(preset("tiny"))  # MiniLM, first 2 of its 6 layers


def test_gpt2_counts_equal_the_built_model_random_and_from_a_local_folder(
    tmp_path: Path,
) -> None:
    small = dict(random_gpt2_layers=2, random_gpt2_width=32, random_gpt2_heads=2)
    _assert_same_parameters(preset("tiny", backbone="random-gpt2", **small))
    # a local GPT-2 folder (config.json + weights), with an n_inner of its own
    from transformers import GPT2Config, GPT2Model

    folder = tmp_path / "gpt2"
    GPT2Model(
        GPT2Config(n_layer=3, n_embd=32, n_head=2, n_inner=48, n_positions=64)
    ).save_pretrained(folder)
    local = preset("tiny", backbone="gpt2", backbone_path=str(folder), backbone_layers=2)
    _assert_same_parameters(local)
    rows, label = count_variants(local)
    assert "gpt2 (pretrained, local:" in label and rows[0]["total"] > rows[0]["trainable"]


def test_more_layers_than_the_backbone_has_is_the_loaders_error() -> None:
    with pytest.raises(ConfigError, match="backbone_layers=7 but MiniLM has 6 layers"):
        counting_model(preset("tiny", backbone_layers=7))


def test_params_imports_neither_transformers_nor_dynamo() -> None:
    """``trajbench params`` in a fresh interpreter: its output, and the modules it
    never needs (transformers, torch._dynamo) absent from sys.modules at the end."""
    script = (
        "import sys\n"
        "sys.argv = ['trajbench', 'params', '--preset', 'tiny', '--json']\n"
        "from trajbench.cli import app\n"
        "try:\n    app()\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
        "print(sorted(m for m in ('transformers', 'torch._dynamo') if m in sys.modules))\n"
    )
    done = run_script(script)
    *payload, loaded = done.stdout.strip().splitlines()
    assert loaded == "[]", loaded
    variants = json.loads("\n".join(payload))["variants"]
    assert [row["variant"] for row in variants] == list(VARIANTS)


def test_help_and_version_do_not_import_torch() -> None:
    script = (
        "import sys\n"
        "from trajbench.cli import app\n"
        "for argv in (['--version'], ['--help'], ['evaluate', '--help'], ['params', '--help']):\n"
        "    sys.argv = ['trajbench', *argv]\n"
        "    try:\n        app()\n    except SystemExit as e:\n        assert not e.code, e.code\n"
        "print('torch' in sys.modules)\n"
    )
    done = run_script(script)
    assert done.stdout.strip().splitlines()[-1] == "False"
    assert "trajbench " in done.stdout and "--preset" in done.stdout
