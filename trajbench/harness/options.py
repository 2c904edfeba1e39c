"""Training options, presets, the learning-rate schedule and the convergence test.

One :class:`TrainingOptions` is what every training command (``train``, ``ablate``,
``fewshot``, ``regress``, ``demo``) takes; the CLI declares each option once in
:mod:`trajbench.cli.commands.options`. ``None`` fields are filled from the preset
(:class:`trajllm.presets.Preset`, the one definition of every preset) by
:meth:`TrainingOptions.resolved`.

This module imports no torch (``trajbench --help`` stays torch-free); the trainer that
uses these options is :func:`trajbench.harness.experiment.train`.

Units. The budget is ``steps`` optimizer steps. Epochs are derived: with ``n`` training
samples and (global) batch ``B`` an epoch is ``ceil(n / B)`` steps, each epoch draws its
own seeded order, and the last epoch is cut where the budget ends.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from trajbench.core.errors import ConfigError, DataError
from trajbench.harness.option_checks import LR_SCHEDULES, check_training_options, option_flag
from trajbench.harness.option_checks import PRECISIONS as PRECISIONS  # the CLI's help
from trajbench.harness.option_checks import check_device_text as check_device_text
from trajbench.schema import MAX_AGENTS, MAX_LANES  # the caps' one definition, re-exported
from trajbench.schema.manifest import Manifest, as_manifest
from trajllm.presets import PRESET_NAMES, get_preset

PRESETS = PRESET_NAMES

FEWSHOT_BUDGETS = ("equal", "proportional")
NO_SELECTION = "none"  # select_split value that turns selection off (report the last step)
CONVERGENCE_TOLERANCE = 0.02
CONVERGENCE_TAIL = 0.2
# options that change how fast a run goes, or its float round-off, not what it learns
NOT_LEARNED = ("device", "threads", "compile", "report_split")


@dataclass
class TrainingOptions:
    """Everything that decides how a model is trained (not which model, data or seed).

    ``None`` = the preset's value (``steps``, ``batch_size``, ``lr``, ``weight_decay``),
    or derived (``warmup_steps``: 5 % of ``steps``; ``eval_every``: ``max(1,
    round(steps / 20))``), or the model preset's (``backbone``, ``backbone_path``).

    - ``lr_schedule``: see :func:`lr_at`. ``grad_clip``: max gradient L2 norm, 0 = off.
    - ``decay_exclusions``: no weight decay on the parameters :func:`no_decay` names.
    - ``early_stopping_patience``: stop when the selection metric has not improved for
      this many steps (checked at evaluations; ``None`` = train the whole budget).
    - ``device``: ``auto`` (CUDA when torch sees one, else CPU) | cpu | cuda | cuda:N.
    - ``precision``: ``fp32`` | ``bf16`` | ``fp16``: ``torch.autocast`` around forward and
      loss; ``fp16`` adds a gradient scaler and needs CUDA; ``bf16`` works on CPU too.
    - ``threads``: torch intra-op threads during the run (None: torch's setting).
    - ``compile``: run the model's forward through ``torch.compile`` (inductor,
      :data:`trajbench.harness.experiment.runtime.COMPILE_SETTINGS`) in the training steps and
      the selection evaluations. The same weights give the same outputs to float
      round-off; the state-dict keys are unchanged (the module is compiled in place).
      Like ``device`` and ``threads`` it is not part of :meth:`learning_key`. A compiler
      that cannot run (no C++ compiler for CPU kernels, no Triton for CUDA ones) or that
      fails is a :class:`ConfigError`, never a silent fall-back to eager.
    - ``max_agents`` / ``max_lanes``: the per-sample caps (nearest first).
    - ``train_split``: default ``train``, else ``mini_train``. ``select_split`` (picks
      the reported checkpoint): default ``train_val`` when the data has it, else none;
      ``"none"`` turns selection off (the last checkpoint is reported).
      ``report_split``: default ``val``, else ``mini_val``.
    - ``model_options``: Traj-LLM model-config fields set over the preset and the variant
      (``{"mode_target": "soft"}``; typed values, checked by
      :func:`trajbench.harness.sweep.model_options.check_model_options`). The LSTM baseline
      refuses them (it has its own config).
    """

    preset: str = "tiny"
    steps: int | None = None
    batch_size: int | None = None
    lr: float | None = None
    weight_decay: float | None = None
    lr_schedule: str = "warmup_cosine"
    warmup_steps: int | None = None
    grad_clip: float = 1.0
    decay_exclusions: bool = True
    eval_every: int | None = None
    early_stopping_patience: int | None = None
    backbone: str | None = None
    backbone_path: str | None = None
    device: str = "auto"
    precision: str = "fp32"
    threads: int | None = None
    compile: bool = False
    max_agents: int = MAX_AGENTS
    max_lanes: int = MAX_LANES
    train_split: str | None = None
    select_split: str | None = None
    report_split: str | None = None
    model_options: dict[str, Any] = field(default_factory=dict)

    def validate(self, name: Callable[[str], str] | None = None) -> None:
        """Raise a one-line :class:`ConfigError` for a value that cannot work (types,
        ranges, names: :func:`trajbench.harness.option_checks.check_training_options`).
        ``name(field)`` is how a field is called in the message (default its flag,
        ``--max-agents``; a run's config.json says ``run.training.max_agents``)."""
        check_training_options(self, name or option_flag)

    def resolved(self) -> TrainingOptions:
        """A copy with the preset's and the derived values filled in (validated)."""
        self.validate()
        base = get_preset(self.preset).training
        steps = self.steps if self.steps is not None else base.steps
        values = replace(
            self,
            steps=int(steps),
            batch_size=int(self.batch_size if self.batch_size is not None else base.batch_size),
            lr=float(self.lr if self.lr is not None else base.lr),
            weight_decay=float(
                self.weight_decay if self.weight_decay is not None else base.weight_decay
            ),
            warmup_steps=int(
                self.warmup_steps
                if self.warmup_steps is not None
                else default_warmup(steps, self.lr_schedule)
            ),
            eval_every=int(
                self.eval_every if self.eval_every is not None else default_eval_every(steps)
            ),
        )
        values.validate()
        return values

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> TrainingOptions:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"unknown training options: {unknown}")
        return cls(**dict(values))

    def learning_key(self) -> dict[str, Any]:
        """The options that change what a run learns (for sweep fingerprints): all but
        ``device``, ``threads``, ``compile`` (round-off only, as the thread count) and the
        report split."""
        values = self.to_dict()
        for name in NOT_LEARNED:
            values.pop(name)
        return values


TRAINING_OPTION_NAMES = tuple(f.name for f in fields(TrainingOptions))


class TrainingViews:
    """Read-only views of ``self.training`` (a :class:`TrainingOptions`), shared by the
    configurations that hold one (a run's, a sweep's, the regression run's). Each is the
    option as given: ``None`` = the preset's value, or not resolved yet."""

    training: TrainingOptions

    @property
    def preset(self) -> str:
        return self.training.preset

    @property
    def device(self) -> str:
        return self.training.device

    @property
    def threads(self) -> int | None:
        return self.training.threads

    @property
    def max_agents(self) -> int:
        return self.training.max_agents

    @property
    def max_lanes(self) -> int:
        return self.training.max_lanes

    @property
    def backbone(self) -> str | None:
        return self.training.backbone

    @property
    def backbone_path(self) -> str | None:
        return self.training.backbone_path

    @property
    def train_split(self) -> str | None:
        return self.training.train_split

    @property
    def select_split(self) -> str | None:
        """The selection split (``"none"``: no selection; None: not resolved yet)."""
        return self.training.select_split

    @property
    def report_split(self) -> str | None:
        return self.training.report_split


def default_warmup(steps: int, schedule: str = "warmup_cosine") -> int:
    """5 % of the budget (rounded down) for ``warmup_cosine``, 0 for the other schedules."""
    return int(0.05 * steps) if schedule == "warmup_cosine" else 0


def default_eval_every(steps: int) -> int:
    """About 20 evaluations per run: ``max(1, round(steps / 20))``."""
    return max(1, round(steps / 20))


def lr_at(step: int, lr: float, steps: int, warmup_steps: int, schedule: str) -> float:
    """The learning rate of optimizer step ``step`` (0-based) of ``steps`` (S).

    With W = ``warmup_steps`` (``warmup_cosine``; 0 for ``cosine``)::

        lr(s) = lr * (s + 1) / W                               for s < W
        lr(s) = lr * 0.5 * (1 + cos(pi * (s - W) / (S - W)))   for W <= s < S

    so warmup rises linearly to ``lr`` and the cosine falls from ``lr`` at s = W towards
    0 at s = S. ``constant``: lr(s) = lr.
    """
    if schedule == "constant":
        return float(lr)
    if schedule not in ("warmup_cosine", "cosine"):
        raise ConfigError(f"unknown lr schedule {schedule!r}; choose one of {LR_SCHEDULES}")
    w = warmup_steps if schedule == "warmup_cosine" else 0
    if step < w:
        return float(lr) * (step + 1) / w
    return float(lr) * 0.5 * (1.0 + math.cos(math.pi * (step - w) / max(steps - w, 1)))


def fewshot_steps(steps: int, fraction: float, budget: str) -> int:
    """Optimizer steps of a few-shot run: ``equal`` gives every ratio the full-data
    budget ``steps``; ``proportional`` gives ``max(1, round(steps * fraction))``."""
    if budget == "equal":
        return int(steps)
    if budget == "proportional":
        return max(1, round(steps * fraction))
    raise ConfigError(f"unknown --fewshot-budget {budget!r}; choose one of {FEWSHOT_BUDGETS}")


# evaluations the convergence rule needs on each side of 0.8 S (fewer: "too short to tell")
MIN_EVALUATIONS_PER_SIDE = 2


def too_short_to_tell(history_steps: Sequence[int], total_steps: int) -> bool:
    """Whether a run has too few evaluations for :func:`converged`'s rule: fewer than
    :data:`MIN_EVALUATIONS_PER_SIDE` at step <= 0.8 S, or fewer after it (e.g. a 40-step
    run evaluated at steps 20 and 40)."""
    cut = (1.0 - CONVERGENCE_TAIL) * total_steps
    head = sum(1 for s in history_steps if s <= cut)
    return min(head, len(history_steps) - head) < MIN_EVALUATIONS_PER_SIDE


def converged(
    history_steps: Sequence[int],
    values: Sequence[float],
    total_steps: int,
    tolerance: float = CONVERGENCE_TOLERANCE,
) -> bool:
    """Whether a curve has flattened over the last 20 % of the budget.

    With m the selection metric at each evaluation (lower is better), S = ``total_steps``,
    ``early`` = the best m over the evaluations at step <= 0.8 S and ``best`` = the best m
    over all of them::

        converged  iff  (early - best) / |early| < tolerance   (tolerance = 0.02)

    (``early == 0``: converged iff best >= early). Non-finite values are ignored; with no
    finite value at or before 0.8 S the run has not converged (False).
    """
    if len(history_steps) != len(values):
        raise ValueError("history_steps and values differ in length")
    pairs = [
        (int(s), float(v)) for s, v in zip(history_steps, values, strict=True) if math.isfinite(v)
    ]
    head = [v for s, v in pairs if s <= (1.0 - CONVERGENCE_TAIL) * total_steps]
    if not head:
        return False
    early = min(head)
    best = min(v for _, v in pairs)
    if early == 0.0:
        return best >= early
    return (early - best) / abs(early) < tolerance


# Parameters that get no weight decay (see :func:`no_decay`).
_NORM_OR_EMBEDDING = re.compile(r"(norm|embedding)$", re.IGNORECASE)
_FREE_PARAMETER = re.compile(r"embed|quer(y|ies)|step|token|^A_log$", re.IGNORECASE)


def no_decay(name: str, ndim: int, module_type: str) -> bool:
    """Whether the trainable parameter ``name`` gets no weight decay.

    Rule (``decay_exclusions``): no decay iff

    1. it has fewer than 2 dimensions (biases, norm gains, Mamba's ``D``, scalars); or
    2. its module's class name ends in ``Norm`` or ``Embedding`` (LayerNorm, RMSNorm,
       BatchNorm..., nn.Embedding tables); or
    3. its own attribute name (the last dotted component) contains ``embed``, ``query``,
       ``queries``, ``step`` or ``token``, or is ``A_log`` (learned mode queries, step
       embeddings, Mamba's state matrix).

    Only the last component counts in 3, so a LoRA matrix of an attention ``query``
    projection (``...self.query.lora_A.0``) and the Linear layers of an MLP called
    ``candidate_embed`` keep their weight decay.
    """
    if ndim < 2:
        return True
    if _NORM_OR_EMBEDDING.search(module_type.rstrip("0123456789d")):
        return True
    return bool(_FREE_PARAMETER.search(name.rsplit(".", 1)[-1]))


def parameter_groups(
    named: Iterable[tuple[str, Any, str]], weight_decay: float, exclusions: bool
) -> tuple[list[dict[str, Any]], list[str]]:
    """AdamW parameter groups from (name, parameter, module class name) triples of the
    trainable parameters: ``[{"params": decayed, "weight_decay": wd}, {"params":
    excluded, "weight_decay": 0}]`` and the excluded names (empty without exclusions)."""
    decayed: list[Any] = []
    excluded: list[Any] = []
    names: list[str] = []
    for name, parameter, module_type in named:
        if exclusions and no_decay(name, int(parameter.ndim), module_type):
            excluded.append(parameter)
            names.append(name)
        else:
            decayed.append(parameter)
    groups = [{"params": decayed, "weight_decay": float(weight_decay)}]
    if excluded:
        groups.append({"params": excluded, "weight_decay": 0.0})
    return groups, names


def named_trainable(model: Any) -> list[tuple[str, Any, str]]:
    """(name, parameter, owning module's class name) of every trainable parameter."""
    out: list[tuple[str, Any, str]] = []
    seen: set[int] = set()
    for module_name, module in model.named_modules():
        for attr, parameter in module.named_parameters(recurse=False):
            if not parameter.requires_grad or id(parameter) in seen:
                continue
            seen.add(id(parameter))
            name = f"{module_name}.{attr}" if module_name else attr
            out.append((name, parameter, type(module).__name__))
    return out


# ------------------------------------------------------------------ split roles


@dataclass(frozen=True)
class Splits:
    """The three roles of a run's data: train on ``train``, pick the checkpoint on
    ``select`` (None: no selection, the last checkpoint is reported), report ``report``."""

    train: str
    select: str | None
    report: str


def resolve_splits(root: Path | str, options: TrainingOptions) -> Splits:
    """The run's splits from the options and the shard folder's manifest.

    Defaults: train ``train`` (else ``mini_train``), selection ``train_val`` when the
    manifest lists it (else none), report ``val`` (else ``mini_val``). ``select_split =
    "none"`` turns selection off. A named split that is absent, or a selection split
    that is the report or the train split or shares sample ids or scenes with either
    (:func:`check_disjoint`), is a :class:`ConfigError` (nothing is trained).
    """
    root = Path(root)
    available = manifest_splits(Manifest.read(root), root)
    train_split = pick_split(options.train_split, "train", "mini_train", available, root, "train")
    report = pick_split(options.report_split, "val", "mini_val", available, root, "report")
    select: str | None
    if options.select_split == NO_SELECTION:
        select = None
    elif options.select_split is not None:
        select = pick_split(options.select_split, "", "", available, root, "selection")
    else:
        select = "train_val" if "train_val" in available else None
    if select is not None:
        for role, other in (("report", report), ("train", train_split)):
            if select == other:
                raise ConfigError(
                    f"{root}: the selection split {select!r} is also the {role} split; "
                    f"select the checkpoint on data that is neither trained on nor reported"
                )
            check_disjoint(root, select, other, role)
    return Splits(train_split, select, report)


def _split_keys(root: Path, split: str) -> tuple[set[str], set[str]]:
    import pyarrow.parquet as pq

    from trajbench import schema

    ids: set[str] = set()
    scenes: set[str] = set()
    for path in schema.shard_paths(root, split):
        try:
            table = pq.read_table(path, columns=["sample_id", "scene_name"])
        except Exception as error:  # a truncated or foreign file: name it
            raise DataError(f"{path}: cannot read sample_id / scene_name ({error})") from None
        ids.update(str(v) for v in table.column("sample_id").to_pylist())
        scenes.update(str(v) for v in table.column("scene_name").to_pylist())
    return ids, scenes


def check_disjoint(root: Path | str, select: str, other: str, role: str) -> None:
    """ConfigError when the selection split shares a sample id or a scene with ``other``."""
    root = Path(root)
    select_ids, select_scenes = _split_keys(root, select)
    other_ids, other_scenes = _split_keys(root, other)
    shared = sorted(select_ids & other_ids)
    if shared:
        raise ConfigError(
            f"{root}: the selection split {select!r} overlaps the {role} split {other!r} "
            f"({len(shared)} shared sample ids, e.g. {shared[0]!r})"
        )
    shared = sorted(select_scenes & other_scenes)
    if shared:
        raise ConfigError(
            f"{root}: the selection split {select!r} shares {len(shared)} scenes with the "
            f"{role} split {other!r} (e.g. {shared[0]!r}); it must be scene-disjoint"
        )


def manifest_splits(manifest: Manifest | Mapping[str, Any], root: Path) -> list[str]:
    """The splits a manifest (typed, or its parsed JSON) lists, else the split folders
    under ``root`` (:meth:`trajbench.schema.manifest.Manifest.split_names`)."""
    return as_manifest(manifest, root).split_names(root)


def pick_split(
    requested: str | None,
    preferred: str,
    fallback: str,
    available: Sequence[str],
    root: Path,
    role: str,
) -> str:
    if requested is not None:
        if requested not in available:
            raise ConfigError(
                f"{root}: no {role} split {requested!r}; the manifest lists {list(available)}"
            )
        return requested
    for name in (preferred, fallback):
        if name in available:
            return name
    flag = "--select-split" if role == "selection" else f"--{role}-split"
    if len(available) == 1:
        raise ConfigError(
            f"{root}: every sample is in the one split {available[0]!r}, so there is no "
            f"{role} split; convert again with --split-mode seeded (a seeded scene split into "
            f"train / val) or pass {flag}"
        )
    raise ConfigError(
        f"{root}: neither {preferred!r} nor {fallback!r} is listed in the manifest "
        f"(splits: {list(available)}); pass {flag} with one of them"
    )
