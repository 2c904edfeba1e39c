"""``--compile``: torch.compile of the model's forward, opt-in.

Tolerance of a compiled model against eager on the same weights: inductor fuses
elementwise chains and reorders float32 reductions, so values differ by round-off only;
``TOLERANCE`` (1e-4, relative and absolute) is about 100x the float32 epsilon times the
tensors' magnitudes here. The compiling tests use the smallest model that exercises
every module; most of this file's time is dynamo tracing it (its data-dependent trims
and the eager lane scan split the forward into about 55 frames) and inductor's C++
builds of its evaluation forward.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import torch
from test_trajllm import make_batch
from typer.testing import CliRunner

from trajbench.cli.commands.options import TRAINING_FLAGS, options_from_cli
from trajbench.core.errors import ConfigError
from trajbench.harness.experiment import RunConfig
from trajbench.harness.experiment.runtime import (
    COMPILE_SETTINGS,
    check_compiler,
    compile_errors,
    compile_model,
)
from trajbench.harness.options import NOT_LEARNED, TrainingOptions
from trajbench.harness.regress import DEFAULT_BASELINE, RegressConfig
from trajllm import build_model, preset

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TOLERANCE = 1e-4
# the smallest model that exercises every module: w/o LLM (no backbone to compile),
# width 16, one Mamba layer of state 4
SMALL = dict(variant="no_llm", hidden=16, num_heads=2, mamba_state=4, latent_dim=4)


@pytest.fixture
def fresh_dynamo() -> Iterator[None]:
    """Dynamo's caches and counters emptied before and after (no compiled code or
    recompile budget carried between tests)."""
    torch._dynamo.reset()
    yield
    torch._dynamo.reset()


# ------------------------------------------------------------------ the option


def test_compile_is_a_training_option_outside_the_learning_key() -> None:
    assert TrainingOptions().compile is False
    assert options_from_cli(compile=True).compile is True
    assert options_from_cli(TrainingOptions(compile=True), compile=None).compile is True
    assert "compile" in TRAINING_FLAGS and "compile" in NOT_LEARNED
    options = TrainingOptions(compile=True, steps=7)
    assert TrainingOptions.from_dict(options.to_dict()) == options
    assert options.learning_key() == TrainingOptions(steps=7).learning_key()
    assert "compile" not in options.learning_key()
    with pytest.raises(ConfigError, match="--compile"):
        TrainingOptions(compile="yes").validate()  # type: ignore[arg-type]


def test_records_without_the_option_read_as_eager() -> None:
    """config.json of older runs and the committed regression baseline have no
    ``compile``: missing = the default (off)."""
    legacy = RunConfig.from_dict({"shards": "s", "out": "o", "training": {"steps": 3}})
    assert legacy.training.compile is False
    stored = json.loads(DEFAULT_BASELINE.read_text())
    # the committed baseline, as a file written before the option existed
    older = {k: v for k, v in stored["config"]["training"].items() if k != "compile"}
    training = {"training": older}  # the run's keys are regress's
    assert RegressConfig.from_dict(training).training.compile is False


def test_the_flag_reaches_train_and_the_sweeps(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import trajbench.harness.experiment as experiment
    from trajbench.cli import _app
    from trajbench.harness import sweep

    seen: dict[str, Any] = {}

    def fake_train(config: RunConfig, **_: Any) -> Path:
        seen["train"] = config.training
        raise ConfigError("stop here")

    def fake_ablation(config: Any, console: Any = None) -> sweep.SweepOutcome:
        seen["ablate"] = config.settings.training
        return sweep.SweepOutcome()

    monkeypatch.setattr(experiment, "train", fake_train)
    monkeypatch.setattr(sweep, "run_ablation", fake_ablation)
    shards = tmp_path / "shards"
    shards.mkdir()
    (shards / "manifest.json").write_text("{}")
    place = ["--shards", str(shards), "--out", str(tmp_path / "out")]
    CliRunner().invoke(_app, ["train", *place, "--compile"])
    assert seen["train"].compile is True
    CliRunner().invoke(_app, ["ablate", *place, "--compile", "--no-lstm"])
    assert seen["ablate"].compile is True
    CliRunner().invoke(_app, ["train", *place, "--no-compile"])
    assert seen["train"].compile is False


# ------------------------------------------------------------------ failures


def test_no_cxx_compiler_is_a_config_error() -> None:
    from torch._inductor import config as inductor_config

    with inductor_config.patch({"cpp.cxx": ("no-such-c++-compiler",)}):
        with pytest.raises(ConfigError, match="needs a C\\+\\+ compiler.*no-such-c\\+\\+-compiler"):
            check_compiler(torch.device("cpu"))
        with pytest.raises(ConfigError, match="C\\+\\+ compiler"):
            compile_model(build_model(preset("tiny", **SMALL)), torch.device("cpu"))
    check_compiler(torch.device("cpu"))  # g++ is back


def test_a_failing_compile_is_a_config_error_not_eager(fresh_dynamo: None) -> None:
    def broken_backend(graph: Any, example_inputs: Any, **_: Any) -> Any:
        raise RuntimeError("backend exploded")

    double = torch.compile(lambda x: 2 * x + 1, backend=broken_backend)
    with pytest.raises(ConfigError, match="training step 1.*backend exploded"):
        with compile_errors(True, "training step 1"):
            double(torch.ones(3))
    # without --compile the context manager changes nothing
    with pytest.raises(ValueError, match="plain"):
        with compile_errors(False, "x"):
            raise ValueError("plain")


# ------------------------------------------------------------------ same outputs


def _loss_and_grads(model: torch.nn.Module, batch: Any) -> tuple[float, dict[str, torch.Tensor]]:
    """Training loss and gradients, the generator seeded first: the decoder samples its
    latent in training, and compiled runs draw it from torch's generator as eager does
    (``fallback_random``)."""
    torch.manual_seed(11)
    model.train()
    model.zero_grad(set_to_none=True)
    loss = model.loss(batch)["total"]  # type: ignore[operator]
    loss.backward()
    grads = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
    return float(loss.detach()), grads


def test_compiled_model_equals_eager_on_the_same_weights(fresh_dynamo: None) -> None:
    """Same seed -> same weights; one small batch with a lane-less sample. Training: the
    loss and every gradient through dynamo and AOT autograd (the ``aot_eager`` backend:
    the traced forward and backward graphs, without inductor's C++ builds); evaluation:
    the trajectories and mode logits of inductor's kernels, as ``--compile`` runs them.
    Both within TOLERANCE, and the compiled modules keep the eager state-dict keys."""
    from torch._dynamo.utils import counters

    eager = build_model(preset("tiny", **SMALL))
    traced = build_model(preset("tiny", **SMALL))
    compiled = build_model(preset("tiny", **SMALL))
    keys = list(compiled.state_dict())
    compile_model(traced, torch.device("cpu"), backend="aot_eager", options=None)
    compile_model(compiled, torch.device("cpu"))
    assert list(compiled.state_dict()) == list(traced.state_dict()) == keys
    assert keys == list(eager.state_dict()) and not any("_orig_mod" in k for k in keys)

    batch = make_batch(b=2, n=3, lanes=4)
    batch.lane_mask[1] = False  # a sample without lanes
    loss_e, grads_e = _loss_and_grads(eager, batch)
    loss_t, grads_t = _loss_and_grads(traced, batch)
    assert loss_t == pytest.approx(loss_e, rel=TOLERANCE, abs=TOLERANCE)
    assert grads_t.keys() == grads_e.keys() and len(grads_e) > 10
    for name, grad in grads_e.items():
        torch.testing.assert_close(grads_t[name], grad, rtol=TOLERANCE, atol=TOLERANCE, msg=name)
    assert counters["stats"]["unique_graphs"] >= 1  # it did trace

    with torch.no_grad():
        out_e, out_c = eager.eval()(batch), compiled.eval()(batch)
    torch.testing.assert_close(out_c.loc, out_e.loc, rtol=TOLERANCE, atol=TOLERANCE)
    torch.testing.assert_close(out_c.mode_logits, out_e.mode_logits, rtol=TOLERANCE, atol=TOLERANCE)
    # the checkpoint of a compiled model loads into an eager one, and vice versa
    eager.load_state_dict(compiled.state_dict())
    compiled.load_state_dict(eager.state_dict())


# ------------------------------------------------------------------ the training loop


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from split_fixtures import write_split_folder

    return write_split_folder(tmp_path_factory.mktemp("compile"), with_maps=False)


def _run_config(shards: Path, out: Path, **training: Any) -> RunConfig:
    options = TrainingOptions(
        steps=2, batch_size=8, eval_every=2, max_agents=8, max_lanes=16, threads=1,
        model_options={"hidden": 16, "num_heads": 2, "mamba_state": 4, "latent_dim": 4},
        **training,
    )  # fmt: skip
    return RunConfig(str(shards), str(out), variant="no_llm", training=options)


def test_train_with_compile_records_it_and_keeps_the_checkpoint_keys(
    shards: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fresh_dynamo: None
) -> None:
    """The loop's wiring, with dynamo's ``eager`` backend (tracing without inductor's
    builds, which the test above covers): a compiled run writes the eager run's
    checkpoint keys, records ``compile`` in config.json, and a backend that fails turns
    the run into a ConfigError naming the step, not an eager run."""
    from trajbench.harness.experiment import load_checkpoint, train

    monkeypatch.setitem(COMPILE_SETTINGS, "backend", "eager")
    eager = train(_run_config(shards, tmp_path / "eager"), progress=False)
    compiled = train(_run_config(shards, tmp_path / "compiled", compile=True), progress=False)
    for kind in ("best", "last"):
        a = load_checkpoint(eager / "checkpoints" / f"{kind}.pt")["model"]
        b = load_checkpoint(compiled / "checkpoints" / f"{kind}.pt")["model"]
        assert list(a) == list(b) and not any("_orig_mod" in k for k in b)
    record = json.loads((compiled / "config.json").read_text())
    assert record["run"]["training"]["compile"] is True
    assert record["training"]["compile"] == {**COMPILE_SETTINGS}
    assert json.loads((eager / "config.json").read_text())["training"]["compile"] is None
    # the same numbers as eager (the eager backend runs the traced graph as it is)
    done_e = json.loads((eager / "DONE").read_text())["best_metrics"]
    done_c = json.loads((compiled / "DONE").read_text())["best_metrics"]
    assert done_c == pytest.approx(done_e, rel=TOLERANCE, abs=TOLERANCE)

    def broken_backend(graph: Any, example_inputs: Any, **_: Any) -> Any:
        raise RuntimeError("backend exploded")

    monkeypatch.setitem(COMPILE_SETTINGS, "backend", broken_backend)
    torch._dynamo.reset()
    with pytest.raises(ConfigError, match="training step 1 .*backend exploded"):
        train(_run_config(shards, tmp_path / "broken", compile=True), progress=False)
