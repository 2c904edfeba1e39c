"""Options shared by the commands, declared once.

Each alias is an ``Annotated`` type carrying its ``typer.Option``; a command writes
``shards: Shards`` and gets the same flag, help text and parsing everywhere.

The training options (every field of :class:`trajbench.harness.options.TrainingOptions`) are
added to a command whole by :func:`with_training_options`: the command declares a
``training: TrainingOptions`` parameter and receives the options given on the command
line over its own defaults (``base``). Each flag defaults to "not given", so commands
with their own presets (``regress``, ``demo``) keep them unless a flag overrides them.
No torch is imported here.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from trajbench.harness.options import (
    LR_SCHEDULES,
    MAX_AGENTS,
    MAX_LANES,
    PRECISIONS,
    PRESETS,
    TRAINING_OPTION_NAMES,
    TrainingOptions,
)

Shards = Annotated[
    Path, typer.Option("--shards", help="Converted shard folder (trajbench convert / synth).")
]
Out = Annotated[
    Path,
    typer.Option(
        "--out", help="Results folder (runs, tables, figures); reruns reuse finished runs."
    ),
]
Ks = Annotated[
    list[str] | None, typer.Option("--k", help="Numbers of modes K, e.g. --k 5 10 (default 5 10).")
]
Seeds = Annotated[
    list[str] | None,
    typer.Option("--seeds", help="Seeds, e.g. --seeds 0 1 2 (default: ablate 0 1 2, fewshot 0)."),
]
Jobs = Annotated[int, typer.Option("--jobs", help="Runs trained in parallel (processes).")]
Bootstrap = Annotated[
    int,
    typer.Option(
        "--bootstrap",
        help="Resamples of the 95 % paired-bootstrap intervals in the tables and curves (>= 100).",
    ),
]
BootstrapSeed = Annotated[
    int, typer.Option("--bootstrap-seed", help="Seed of the bootstrap's random generator.")
]
# one quiet flag for every command that shows progress (--no-progress: the same flag)
NoProgress = Annotated[
    bool,
    typer.Option(
        "--quiet",
        "-q",
        "--no-progress",
        help="No progress: neither the bars (terminal) nor the progress lines (log file).",
    ),
]
Columns = Annotated[
    str,
    typer.Option(
        "--columns",
        help="Table columns in Markdown, CSV and LaTeX: paper (minADE_K, minFDE_K, MR_K "
        "endpoint, minADE_1, Δ minADE_K with its interval) | full | a comma list of column "
        "keys (the JSON always has all).",
    ),
]
EvalDevice = Annotated[
    str,
    typer.Option("--device", help="auto (CUDA when present, as in train) | cpu | cuda | cuda:N."),
]
Folds = Annotated[
    int | None,
    typer.Option(
        "--folds",
        help="Scene-fold cross-validation: split the scenes of the train, selection and "
        "report splits into N seeded folds; each fold trains on the other scenes (one of "
        "them held apart for checkpoint selection, none with --select-split none) and is "
        "reported on its own; the tables pool the folds and resample the scenes.",
    ),
]
FoldSeed = Annotated[
    int, typer.Option("--fold-seed", help="Seed of the scene permutation that makes the folds.")
]
ReportCheckpoint = Annotated[
    str,
    typer.Option(
        "--report-checkpoint",
        help="Which checkpoint of each run the tables report: selected (best on the "
        "selection split) or last (the final step; the selection curve is still recorded). "
        "Not part of the runs' identity: the same runs can be reported either way.",
    ),
]


# ------------------------------------------------------------------ training options

_NOT_GIVEN = "default: "


def _help(text: str, default: str) -> str:
    return f"{text} ({_NOT_GIVEN}{default})."


Preset = Annotated[
    str | None, typer.Option("--preset", help=_help(f"Preset: {' | '.join(PRESETS)}", "tiny"))
]
Steps = Annotated[
    int | None,
    typer.Option("--steps", help=_help("Optimizer steps; epochs are derived", "the preset's")),
]
BatchSize = Annotated[
    int | None, typer.Option("--batch-size", help=_help("Global batch size", "the preset's"))
]
LearningRate = Annotated[
    float | None, typer.Option("--lr", help=_help("Peak learning rate", "the preset's"))
]
WeightDecay = Annotated[
    float | None,
    typer.Option("--weight-decay", help=_help("AdamW weight decay", "the preset's")),
]
LrSchedule = Annotated[
    str | None,
    typer.Option(
        "--lr-schedule",
        help=_help(f"Learning-rate schedule: {' | '.join(LR_SCHEDULES)}", "warmup_cosine"),
    ),
]
WarmupSteps = Annotated[
    int | None,
    typer.Option("--warmup-steps", help=_help("Linear warmup steps", "5 % of --steps")),
]
GradClip = Annotated[
    float | None,
    typer.Option("--grad-clip", help=_help("Max gradient L2 norm, 0 = no clipping", "1.0")),
]
DecayExclusions = Annotated[
    bool | None,
    typer.Option(
        "--decay-exclusions/--no-decay-exclusions",
        help=_help("No weight decay on norms, biases, embeddings and learned queries", "on"),
    ),
]
EvalEvery = Annotated[
    int | None,
    typer.Option(
        "--eval-every", help=_help("Steps between selection-split evaluations", "steps / 20")
    ),
]
EarlyStoppingPatience = Annotated[
    int | None,
    typer.Option(
        "--early-stopping-patience",
        help=_help("Stop after this many steps without improvement on the selection split", "off"),
    ),
]
Backbone = Annotated[
    str | None,
    typer.Option("--backbone", help=_help("gpt2 | minilm | random-gpt2", "the preset's")),
]
BackbonePath = Annotated[
    str | None,
    typer.Option(
        "--backbone-path", help=_help("Local folder of pretrained backbone weights", "none")
    ),
]
Device = Annotated[
    str | None,
    typer.Option("--device", help=_help("auto | cpu | cuda | cuda:N", "auto: CUDA when present")),
]
Precision = Annotated[
    str | None,
    typer.Option(
        "--precision",
        help=_help(f"{' | '.join(PRECISIONS)} (fp16 needs CUDA; bf16 runs on CPU too)", "fp32"),
    ),
]
Threads = Annotated[
    int | None, typer.Option("--threads", help=_help("torch CPU threads per run", "torch's"))
]
Compile = Annotated[
    bool | None,
    typer.Option(
        "--compile/--no-compile",
        help=_help(
            "Run the model's forward through torch.compile (inductor; needs a C++ compiler "
            "on CPU, Triton on CUDA); same weights, same outputs to round-off, not part of "
            "a run's identity",
            "off",
        ),
    ),
]
MaxAgents = Annotated[
    int | None,
    typer.Option(
        "--max-agents",
        help=_help("Agents per sample, nearest first (incl. the target)", str(MAX_AGENTS)),
    ),
]
MaxLanes = Annotated[
    int | None,
    typer.Option(
        "--max-lanes", help=_help("Lane segments per sample, nearest first", str(MAX_LANES))
    ),
]
TrainSplit = Annotated[
    str | None,
    typer.Option("--train-split", help=_help("Training split", "train, else mini_train")),
]
SelectSplit = Annotated[
    str | None,
    typer.Option(
        "--select-split",
        help=_help(
            "Split that picks the checkpoint; 'none' reports the last checkpoint",
            "train_val when present, else none",
        ),
    ),
]
ReportSplit = Annotated[
    str | None,
    typer.Option("--report-split", help=_help("Split that is reported", "val, else mini_val")),
]
ModelOptions = Annotated[
    list[str] | None,
    typer.Option(
        "--model-option",
        metavar="KEY=VALUE",
        help="Set a Traj-LLM model-config field (trajllm/config.py TrajLLMConfig) over the "
        "preset and the variant, e.g. --model-option mode_target=soft --model-option "
        "detach_mode_head=true; repeatable. VALUE by the field's type: true/false/1/0, "
        "integer, number, text, 'none' for an optional field. Part of each Traj-LLM run's "
        "identity and stated in every table. Not for fields with their own flags (variant, "
        "num_modes = --k, seed, backbone, lr, weight_decay, batch_size, epochs = --steps) "
        "or fixed by the data (history_steps, future_steps, num_agent_types). Traj-LLM "
        "only: the LSTM baseline has its own config and takes none (default: none).",
    ),
]

# every TrainingOptions field, in the dataclass's order, with its flag's alias
TRAINING_FLAGS: dict[str, Any] = {
    "preset": Preset,
    "steps": Steps,
    "batch_size": BatchSize,
    "lr": LearningRate,
    "weight_decay": WeightDecay,
    "lr_schedule": LrSchedule,
    "warmup_steps": WarmupSteps,
    "grad_clip": GradClip,
    "decay_exclusions": DecayExclusions,
    "eval_every": EvalEvery,
    "early_stopping_patience": EarlyStoppingPatience,
    "backbone": Backbone,
    "backbone_path": BackbonePath,
    "device": Device,
    "precision": Precision,
    "threads": Threads,
    "compile": Compile,
    "max_agents": MaxAgents,
    "max_lanes": MaxLanes,
    "train_split": TrainSplit,
    "select_split": SelectSplit,
    "report_split": ReportSplit,
    "model_options": ModelOptions,
}
assert tuple(TRAINING_FLAGS) == TRAINING_OPTION_NAMES, "declare every training option once"


def options_from_cli(base: TrainingOptions | None = None, **given: Any) -> TrainingOptions:
    """``base`` (default: ``TrainingOptions()``) with every flag that was given (not None)
    put over it. ``model_options`` is given as the ``--model-option`` texts
    (``["mode_target=soft"]``); they are parsed by the fields' types and set over the
    base's own model options. Raises :class:`~trajbench.core.errors.ConfigError` via
    ``validate`` and, when there are model options, their check against the preset
    (:func:`trajbench.harness.sweep.model_options.check_model_options`; torch is imported then)."""
    from dataclasses import replace

    unknown = sorted(set(given) - set(TRAINING_OPTION_NAMES))
    if unknown:
        raise TypeError(f"not training options: {unknown}")
    chosen = {name: value for name, value in given.items() if value is not None}
    if "backbone_path" in chosen:
        chosen["backbone_path"] = str(chosen["backbone_path"])
    base = base if base is not None else TrainingOptions()
    texts = chosen.pop("model_options", None)
    options = replace(base, **chosen)
    options.validate()
    if texts or options.model_options:
        from trajbench.harness.sweep import model_options as mo

        parsed = mo.parse_model_options(texts) if texts else {}
        merged = {**options.model_options, **parsed}
        options = replace(options, model_options=mo.check_model_options(merged, options.preset))
    return options


F = TypeVar("F", bound=Callable[..., Any])


def with_training_options(func: F) -> F:
    """Add every training flag to a typer command function.

    The function declares ``training: TrainingOptions`` (no default). The wrapper's
    signature replaces it by the flags of :data:`TRAINING_FLAGS` (all default None =
    not given) and calls the function with ``training`` = :func:`options_from_cli` of the
    given flags over ``TrainingOptions()``; a command with its own defaults merges them
    itself from ``training_given`` (the flags given, when it declares that parameter).
    """
    signature = inspect.signature(func, eval_str=True)
    own = [p for p in signature.parameters.values() if p.name not in ("training", "training_given")]
    wants_given = "training_given" in signature.parameters
    flags = [
        inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=None, annotation=alias)
        for name, alias in TRAINING_FLAGS.items()
    ]

    @functools.wraps(func)
    def wrapper(**kwargs: Any) -> Any:
        given = {name: kwargs.pop(name) for name in TRAINING_FLAGS}
        if not given["model_options"]:  # a repeatable flag not given: [] or None
            given["model_options"] = None
        kwargs["training"] = options_from_cli(**given)
        if wants_given:
            kwargs["training_given"] = {n: v for n, v in given.items() if v is not None}
        return func(**kwargs)

    parameters = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own] + flags
    wrapper.__signature__ = signature.replace(parameters=parameters)  # type: ignore[attr-defined]
    wrapper.__annotations__ = {p.name: p.annotation for p in parameters}
    return wrapper  # type: ignore[return-value]
