"""What a sweep's tables state about their runs: the trainable parameters of each
variant, the backbone (and whether it is pretrained) and the provenance block."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from trajbench.eval import provenance as prov
from trajbench.harness.sweep.baseline_eval import sweep_caps
from trajbench.harness.sweep.model_options import apply_model_options, describe_in_effect
from trajbench.harness.sweep.settings import RunResult, RunSpec, SweepSettings, split_size
from trajbench.report import tables
from trajbench.schema.manifest import Manifest
from trajllm.llm import backbone_label
from trajllm.model import build_model, count_trainable_parameters
from trajllm.presets import preset as make_preset


def trainable_parameters(spec: RunSpec, settings: SweepSettings) -> int | None:
    """Trainable parameters of a Traj-LLM variant as built for these settings (the
    model is built, not trained); ``None`` for other models."""
    if spec.model != "trajllm":
        return None
    return _trajllm_parameters(
        settings.preset,
        spec.variant,
        spec.k,
        settings.backbone,
        None if settings.backbone_path is None else str(settings.backbone_path),
        json.dumps(settings.training.model_options, sort_keys=True),
    )


_PARAMETER_CACHE: dict[tuple[Any, ...], int] = {}


def _trajllm_parameters(
    preset: str,
    variant: str,
    k: int,
    backbone: str | None,
    backbone_path: str | None,
    model_options: str = "{}",
) -> int:
    """``model_options``: the model options as JSON (hashable, for the cache key)."""
    key = (preset, variant, k, backbone, backbone_path, model_options)
    if key not in _PARAMETER_CACHE:
        config = make_preset(
            preset, variant=variant, num_modes=k, backbone=backbone, backbone_path=backbone_path
        )
        config = apply_model_options(config, json.loads(model_options))
        _PARAMETER_CACHE[key] = count_trainable_parameters(build_model(config))
    return _PARAMETER_CACHE[key]


def backbone_text(settings: SweepSettings) -> str:
    """The backbone of the LLM variants, with whether its weights are pretrained (the
    model options included: they may set e.g. ``backbone_layers``)."""
    config = make_preset(
        settings.preset,
        backbone=settings.backbone,
        backbone_path=None if settings.backbone_path is None else str(settings.backbone_path),
    )
    return backbone_label(apply_model_options(config, settings.training.model_options))


def data_fingerprint_text(root: Path) -> str:
    """Which data, independent of where the folder lives: the manifest's ``fingerprint``
    (sha256 of the converter's source files) and a digest of the shards themselves,
    sha256 over ``"<split>/<file>:<sha256>\\n"`` of every shard the manifest lists (splits
    and files in sorted order); 16 hex digits each. Equal digests: byte-identical shards."""
    manifest = Manifest.read(root)
    source = (manifest.fingerprint or "")[:16] or "not recorded"
    entries = [
        f"{split}/{entry.file}:{entry.sha256}\n"
        for split in sorted(manifest.shards or {})
        for entry in sorted((manifest.shards or {})[split], key=lambda e: e.file)
    ]
    if entries and all(not line.endswith(":None\n") for line in entries):
        shards = hashlib.sha256("".join(entries).encode()).hexdigest()[:16]
    else:
        shards = "not recorded"
    return f"source files {source}, shards {shards}"


#: The packages whose versions change what a run computes, in the order the provenance
#: line names them (each run's ``env.json`` records them; ``trajbench.harness.experiment.runtime``).
TRAINING_SOFTWARE = ("torch", "numpy", "transformers", "tokenizers", "safetensors", "mambapy")


def training_software_text(run_dirs: Sequence[str | Path]) -> str:
    """The package versions the runs were trained with, read from each run's ``env.json``:
    every distinct set as ``"torch 2.13.0+cpu, numpy 1.26.4, transformers 5.27.1, ..."``
    with its run count, most runs first; a package a run did not record reads ``?`` (its
    env.json predates the record). Folders without ``env.json`` (untrained baselines) are
    not counted; with none at all the text says so."""
    counts: dict[str, int] = {}
    for run_dir in run_dirs:
        path = Path(run_dir) / "env.json"
        if not path.is_file():
            continue
        env = json.loads(path.read_text())
        versions = {**env, **(env.get("packages") or {})}
        text = ", ".join(f"{name} {versions.get(name) or '?'}" for name in TRAINING_SOFTWARE)
        counts[text] = counts.get(text, 0) + 1
    if not counts:
        return "not recorded (no trained run)"
    ranked = sorted(counts.items(), key=lambda item: (-item[1], item[0]))
    return "; ".join(f"{text} ({n} run{'s' if n != 1 else ''})" for text, n in ranked)


def make_provenance(
    settings: SweepSettings,
    train_split: str,
    val_split: str,
    extra: Mapping[str, str] | None = None,
    runs: Sequence[RunResult] = (),
) -> prov.Provenance:
    """Data source, backbone (and whether pretrained), preset, seeds, commit, plus the
    splits: ``val_split`` is the reported split; ``runs`` say which split selected
    their checkpoints ("last checkpoint, no selection split" where none did)."""
    source = prov.data_source(settings.shards)
    max_agents, max_lanes = sweep_caps(settings)
    training = getattr(settings, "training", None)
    budget = getattr(training, "steps", None) if training is not None else None
    epochs = getattr(settings, "epochs", None)
    details = {
        "data folder": str(settings.shards),
        "data fingerprint": data_fingerprint_text(Path(settings.shards)),
        "train split": f"{train_split} ({split_size(Path(settings.shards), train_split)} samples)",
        "reported split": f"{val_split} ({split_size(Path(settings.shards), val_split)} samples)",
        "checkpoint selection": (
            f"last checkpoint of every run (--report-checkpoint last: the selection split's "
            f"curve is recorded but picks nothing); reported on {val_split}"
            if getattr(settings, "report_checkpoint", "selected") == "last"
            else tables.selection_text(runs, val_split)
            if runs
            else "not recorded (no runs)"
        ),
        "training budget": (
            f"{budget} steps"
            if budget is not None
            else f"{epochs} epochs"
            if epochs is not None
            else "preset default"
        ),
        "caps": f"{max_agents} agents, {max_lanes} lane segments per sample (models and baselines)",
        prov.MODEL_OPTIONS_KEY: _model_options_text(training),
        "training software": training_software_text([run.run_dir for run in runs]),
    }
    details.update(extra or {})
    return prov.Provenance(
        data_source=source.label,
        backbone=backbone_text(settings),
        preset=settings.preset,
        seeds=list(settings.seeds),
        commit=prov.git_commit(),
        date=prov.utc_now(),
        command=prov.command_line(),
        extra=details,
    )


def _model_options_text(training: Any) -> str:
    """The provenance line's value: the options beyond the preset's base that the
    Traj-LLM runs have, the preset's own and ``--model-option`` ones
    (:func:`~trajbench.harness.sweep.model_options.describe_in_effect`), ``"none"`` without any."""
    options = getattr(training, "model_options", None) or {}
    return describe_in_effect(options, training.preset)
