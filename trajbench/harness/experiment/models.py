"""Model factories: how ``RunConfig(model=...)`` builds its model and how a checkpoint
rebuilds it (:func:`register_model`; ``trajllm``, ``lstm`` and ``lstm_cv`` are registered
here), and plug-in models (:func:`plugin_factory`).

A plug-in model is named ``package.module:factory`` (imported from ``sys.path``) or by an
entry point of the group :data:`PLUGIN_GROUP` (``[project.entry-points."trajbench.models"]
mymodel = "package.module:factory"`` in its package's ``pyproject.toml``). ``factory(k=K)``
returns an ``nn.Module`` with ``loss(batch) -> {"total": tensor, ...}`` and
``predict(batch, k) -> Prediction`` (docs/extending.md). A checkpoint stores the name and
``{"k": K}``, so ``evaluate`` rebuilds it by calling the factory again.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from torch import nn

from trajbench import schema
from trajbench.baselines.learned import build_learned_baseline
from trajbench.core.errors import ConfigError
from trajbench.core.plugins import load_factory
from trajbench.harness.experiment.config import RunConfig
from trajbench.schema.manifest import Manifest
from trajllm.config import TrajLLMConfig
from trajllm.model import backbone_label, build_model
from trajllm.presets import preset


@dataclass
class BuiltModel:
    """A freshly built model plus what the trainer and the run directory need to know.

    ``config`` is a JSON-able dict from which the model factory's ``rebuild`` makes the
    same architecture again (stored in config.json and in every checkpoint).
    """

    module: nn.Module
    config: dict[str, Any]
    backbone: str
    top_c: int | None = None


# (run config, the model config a checkpoint stores) -> (the model config and backbone
# label that run config gives on the stored config's time grid)
Expected = Callable[[RunConfig, Mapping[str, Any]], tuple[dict[str, Any], str]]


@dataclass
class ModelFactory:
    build: Callable[[RunConfig], BuiltModel]
    rebuild: Callable[[Mapping[str, Any]], nn.Module]
    expected: Expected | None = None


_MODEL_FACTORIES: dict[str, ModelFactory] = {}


def register_model(
    name: str,
    build: Callable[[RunConfig], BuiltModel],
    rebuild: Callable[[Mapping[str, Any]], nn.Module],
    expected: Expected | None = None,
) -> None:
    """Make ``RunConfig(model=name)`` build with ``build`` and checkpoints rebuild with
    ``rebuild`` (tests register small stand-ins this way). ``expected`` gives, without
    building anything, the model config and backbone label a run config builds on a
    stored config's time grid: evaluation refuses a config.json whose settings do not
    give the model its checkpoint holds."""
    _MODEL_FACTORIES[name] = ModelFactory(build, rebuild, expected)


def shard_grid(config: RunConfig) -> schema.TimeGrid | None:
    """The time grid of the run's shard folder (its manifest), None without a manifest."""
    if not (Path(config.shards) / "manifest.json").is_file():
        return None
    return Manifest.read(config.shards).grid


def _trajllm_config(
    config: RunConfig, model_options: bool = True, lengths: Mapping[str, int] | None = None
) -> Any:
    """The preset with the run's variant, K, seed, backbone and top_c and the shards'
    history / future steps (``lengths`` when given: ``history_steps`` / ``future_steps``),
    then (unless ``model_options`` is False) the training options' ``model_options``."""
    overrides: dict[str, Any] = {
        "variant": config.variant,
        "num_modes": config.k,
        "seed": config.seed,
    }
    if lengths is not None:
        overrides.update(lengths)
    elif (grid := shard_grid(config)) is not None:  # the data's lengths, not the preset's
        overrides["history_steps"] = grid.history_steps
        overrides["future_steps"] = grid.future_steps
    # training hyper-parameters come from TrainingOptions, not from the model config
    for name, value in (
        ("backbone", config.training.backbone),
        ("backbone_path", config.training.backbone_path),
        ("top_c", config.top_c),
    ):
        if value is not None:
            overrides[name] = value
    built = preset(config.training.preset, **overrides)
    given = dict(config.training.model_options) if model_options else {}
    unknown = sorted(set(given) - {f.name for f in fields(TrajLLMConfig)})
    if unknown:
        raise ConfigError(f"--model-option: unknown Traj-LLM config keys {unknown}")
    # replace, not preset(): a None value (e.g. backbone_dropout=none) is a value here
    return replace(built, **given) if given else built


def _build_trajllm(config: RunConfig) -> BuiltModel:
    model_config = _trajllm_config(config)
    return BuiltModel(
        module=build_model(model_config),
        config=model_config.to_dict(),
        backbone=str(backbone_label(model_config)),
        top_c=int(model_config.top_c),
    )


def _expected_trajllm(config: RunConfig, stored: Mapping[str, Any]) -> tuple[dict[str, Any], str]:
    lengths = {k: stored[k] for k in ("history_steps", "future_steps") if k in stored}
    model_config = _trajllm_config(config, lengths=lengths)
    return model_config.to_dict(), str(backbone_label(model_config))


def _rebuild_trajllm(values: Mapping[str, Any]) -> nn.Module:
    module: nn.Module = build_model(TrajLLMConfig.from_dict(dict(values)))
    return module


def _build_lstm(config: RunConfig, trajectory_anchor: bool = False) -> BuiltModel:
    """The learned baseline (the preset's hidden size), trained with the same options;
    ``trajectory_anchor``: model ``lstm_cv`` (its positions are residuals on the target's
    constant-velocity path, :mod:`trajbench.baselines.learned`)."""
    if config.training.model_options:
        raise ConfigError(
            f"--model-option {sorted(config.training.model_options)}: Traj-LLM model options "
            "do not apply to the LSTM baseline (it has its own config)"
        )
    values = _lstm_values(config, trajectory_anchor)
    return BuiltModel(
        module=build_learned_baseline(**values), config=values, backbone=_LSTM_BACKBONE
    )


_LSTM_BACKBONE = "none (LSTM baseline)"


def _lstm_values(
    config: RunConfig, trajectory_anchor: bool, lengths: Mapping[str, int] | None = None
) -> dict[str, Any]:
    hyper = _trajllm_config(config, model_options=False, lengths=lengths)
    values: dict[str, Any] = {"k": config.k, "hidden": int(hyper.hidden)}
    if hyper.future_steps != schema.NUSCENES_GRID.future_steps:
        # absent on the nuScenes grid: the stored configs of those runs stay as they were
        values["future_steps"] = int(hyper.future_steps)
    if trajectory_anchor:  # absent for "lstm": its stored configs stay as they were
        values["trajectory_anchor"] = True
    return values


def _expected_lstm(
    config: RunConfig, stored: Mapping[str, Any], trajectory_anchor: bool = False
) -> tuple[dict[str, Any], str]:
    future = stored.get("future_steps", schema.NUSCENES_GRID.future_steps)
    return _lstm_values(config, trajectory_anchor, {"future_steps": future}), _LSTM_BACKBONE


def _build_lstm_cv(config: RunConfig) -> BuiltModel:
    return _build_lstm(config, trajectory_anchor=True)


def _rebuild_lstm(values: Mapping[str, Any]) -> nn.Module:
    module: nn.Module = build_learned_baseline(
        k=int(values["k"]),
        hidden=int(values["hidden"]),
        future_steps=int(values.get("future_steps", schema.NUSCENES_GRID.future_steps)),
        trajectory_anchor=bool(values.get("trajectory_anchor", False)),
    )
    return module


register_model("trajllm", _build_trajllm, _rebuild_trajllm, _expected_trajllm)
register_model("lstm", _build_lstm, _rebuild_lstm, _expected_lstm)
register_model(
    "lstm_cv",
    _build_lstm_cv,
    _rebuild_lstm,
    lambda config, stored: _expected_lstm(config, stored, trajectory_anchor=True),
)


PLUGIN_GROUP = "trajbench.models"
PLUGIN_BACKBONE = "none (plug-in model)"


def _load_plugin(name: str) -> Callable[..., Any] | None:
    """The factory callable named ``module:attribute`` or by a :data:`PLUGIN_GROUP` entry
    point (None: neither form)."""
    return load_factory(name, PLUGIN_GROUP, f"--model {name}")


def _checked_module(name: str, factory: Callable[..., Any], k: int) -> nn.Module:
    module = factory(k=k)
    if not isinstance(module, nn.Module):
        raise ConfigError(
            f"--model {name}: the factory returned {type(module).__name__}, not an nn.Module"
        )
    missing = [m for m in ("loss", "predict") if not callable(getattr(module, m, None))]
    if missing:
        raise ConfigError(
            f"--model {name}: the model has no {' / '.join(missing)} method "
            "(loss(batch) -> dict with 'total', predict(batch, k) -> Prediction; docs/extending.md)"
        )
    return module


def plugin_factory(name: str) -> ModelFactory | None:
    """A :class:`ModelFactory` for a plug-in model name (None: not a plug-in name).

    ``build`` calls ``factory(k=config.k)`` after the trainer has seeded torch with the
    run's seed; the stored model config is ``{"k": K}`` and ``rebuild`` calls the factory
    with it. The module's ``backbone`` attribute, if any, labels the run's backbone."""
    factory = _load_plugin(name)
    if factory is None:
        return None

    def build(config: RunConfig) -> BuiltModel:
        if config.training.model_options:
            raise ConfigError(
                f"--model-option {sorted(config.training.model_options)}: Traj-LLM model "
                f"options do not apply to the plug-in model {name} (it takes K only)"
            )
        module = _checked_module(name, factory, config.k)
        label = str(getattr(module, "backbone", PLUGIN_BACKBONE))
        return BuiltModel(module=module, config={"k": config.k}, backbone=label)

    def rebuild(values: Mapping[str, Any]) -> nn.Module:
        return _checked_module(name, factory, int(values["k"]))

    return ModelFactory(build, rebuild)


def _factory(name: str) -> ModelFactory:
    if name not in _MODEL_FACTORIES:
        plugin = plugin_factory(name)
        if plugin is None:
            raise ConfigError(
                f"unknown model {name!r}; choose one of {sorted(_MODEL_FACTORIES)}, or name "
                "your own as package.module:factory (docs/extending.md)"
            )
        _MODEL_FACTORIES[name] = plugin
    return _MODEL_FACTORIES[name]


def is_plugin(name: str) -> bool:
    """Whether ``name`` is a plug-in model (``module:factory`` or an entry point; a
    ``module:factory`` that does not import is a ConfigError that says so)."""
    if name in ("trajllm", "lstm", "lstm_cv"):
        return False
    if name in _MODEL_FACTORIES:
        return True
    return plugin_factory(name) is not None
