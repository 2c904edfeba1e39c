"""Building blocks of the sweep tables: metric columns at k = 1 and K, bootstrap
intervals from per-sample metrics, convergence flags and the checkpoint-selection
statement. :mod:`trajbench.harness.sweep` assembles Tables V-VIII from them.

Per-sample metrics come from each run's ``per_sample_<split>.parquet`` (written by
:func:`trajbench.harness.experiment.evaluate`) and each baseline's cached copy
(:func:`trajbench.harness.sweep.evaluate_baselines`). A result object here is anything with a
``per_sample`` path (or None) and, for trained runs, ``spec.seed``; a result without
``spec`` is a deterministic baseline, one row broadcast over the seeds it is paired with.

Intervals (:mod:`trajbench.eval.bootstrap`):

- ``Δ vs Traj-LLM`` of a row: :func:`~trajbench.eval.bootstrap.paired_bootstrap` of the row's
  per-sample errors against the full model's, seed s paired with seed s and sample i
  with sample i;
- a few-shot point: :func:`~trajbench.eval.bootstrap.bootstrap_mean` of its per-sample errors.

Both resample scenes, the samples within each and the seeds (``level="scenes"``) when
the reference's per-sample frame records each sample's ``scene_name``, else samples and
seeds; ``level="samples"`` asks for the two-level interval on purpose (the secondary,
sample-level column). :func:`interval_scope` says which one a table's intervals are.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from trajbench.core.errors import DataError
from trajbench.eval.bootstrap import DEFAULT_RESAMPLES, Interval, bootstrap_mean, paired_bootstrap
from trajbench.eval.evaluation import per_sample_matrix, read_per_sample
from trajbench.eval.run_record import CONFIG_FILE, RunDone, RunRecord
from trajbench.report.table import Column, Stat

# Metrics in the tables, each at k = 1 and k = K (never a bare "MR").
TABLE_METRICS = ("minADE", "minFDE", "MR_nuscenes", "MR_endpoint")
MR_NOTE = (
    "MR_k (nuScenes): the devkit's MissRateTopK_2, a miss iff every top-k mode's pointwise "
    "maximum error >= 2 m; MR_k (endpoint): a miss iff the minFDE mode's final error > 2 m "
    "(the paper's convention). k = 1 scores the most probable mode alone."
)
# AV2's single-agent metrics at k = K, shown beside the nuScenes ones when the runs have them
AV2_TABLE_METRICS = ("av2_minADE", "av2_minFDE", "av2_MR", "av2_brier_minFDE")
AV2_NOTE = (
    "AV2 columns (av2.datasets.motion_forecasting.eval.metrics at k = K): minADE_K (AV2) is "
    "the ADE of the mode with the least final error, not the least ADE; MR_K (AV2) a miss iff "
    "that mode's final error > 2 m; brier-minFDE_K (AV2) = its final error + (1 - p)^2 with "
    "the mode's probability as predicted."
)
CONVERGED_NOTE = (
    "Converged: as recorded by the trainer (the selection-split curve over the last 20 % of "
    "training improved by less than 2 %); 'no' flags a run that was still improving when it "
    "stopped, so its numbers measure the budget as much as the model; 'too short to tell': "
    "fewer than two evaluations on either side of 80 % of training. '-': not recorded."
)


def metric_keys(k: int) -> list[str]:
    """``minADE_1, minFDE_1, MR_nuscenes_1, MR_endpoint_1, minADE_K, ...``."""
    return [f"{m}_{kk}" for kk in sorted({1, int(k)}) for m in TABLE_METRICS]


def metric_columns(k: int) -> list[Column]:
    """Columns of :func:`metric_keys`, with Markdown and LaTeX headers."""
    columns = []
    for kk in sorted({1, int(k)}):
        columns += [
            Column(f"minADE_{kk}", f"minADE_{kk}", rf"minADE$_{{{kk}}}$"),
            Column(f"minFDE_{kk}", f"minFDE_{kk}", rf"minFDE$_{{{kk}}}$"),
            Column(
                f"MR_nuscenes_{kk}", f"MR_{kk} (nuScenes)", rf"MR$_{{{kk}}}^{{\mathrm{{nuSc}}}}$"
            ),
            Column(
                f"MR_endpoint_{kk}", f"MR_{kk} (endpoint)", rf"MR$_{{{kk}}}^{{\mathrm{{end}}}}$"
            ),
        ]
    return columns


def av2_metric_keys(k: int) -> list[str]:
    """``av2_minADE_K, av2_minFDE_K, av2_MR_K, av2_brier_minFDE_K``."""
    return [f"{m}_{int(k)}" for m in AV2_TABLE_METRICS]


def has_av2_metrics(results: Iterable[Any], k: int) -> bool:
    """Whether any result's metrics hold AV2's (runs and baselines on AV2 shards)."""
    return any(f"av2_minADE_{int(k)}" in (getattr(r, "metrics", None) or {}) for r in results)


def av2_metric_columns(k: int) -> list[Column]:
    """Columns of :func:`av2_metric_keys`, labelled with their convention (:data:`AV2_NOTE`)."""
    labels = {
        "av2_minADE": ("minADE_{k} (AV2)", r"minADE$_{{{k}}}^{{\mathrm{{AV2}}}}$"),
        "av2_minFDE": ("minFDE_{k} (AV2)", r"minFDE$_{{{k}}}^{{\mathrm{{AV2}}}}$"),
        "av2_MR": ("MR_{k} (AV2)", r"MR$_{{{k}}}^{{\mathrm{{AV2}}}}$"),
        "av2_brier_minFDE": ("brier-minFDE_{k} (AV2)", r"b-minFDE$_{{{k}}}^{{\mathrm{{AV2}}}}$"),
    }
    return [
        Column(f"{m}_{k}", labels[m][0].format(k=k), labels[m][1].format(k=k))
        for m in AV2_TABLE_METRICS
    ]


def delta_columns(k: int, sample_level: bool = False) -> list[Column]:
    """``Δ minADE_K`` / ``Δ minFDE_K`` against the full model, with 95 % intervals
    (scene-level where scenes are recorded); ``sample_level`` adds the secondary
    sample-level interval of Δ minADE_K (key ``delta_minADE_K_samples``)."""
    secondary = [
        Column(
            f"delta_minADE_{k}_samples",
            f"Δ minADE_{k} [95% CI, samples only]",
            rf"$\Delta$minADE$_{{{k}}}$ [95\% CI, samples]",
            kind="interval",
        )
    ]
    top_mode = [
        Column(
            "delta_minADE_1",
            "Δ minADE_1 vs Traj-LLM [95% CI]",
            r"$\Delta$minADE$_{1}$ [95\% CI]",
            kind="interval",
        )
    ]
    return [
        *(top_mode if int(k) != 1 else []),
        Column(
            f"delta_minADE_{k}",
            f"Δ minADE_{k} vs Traj-LLM [95% CI]",
            rf"$\Delta$minADE$_{{{k}}}$ [95\% CI]",
            kind="interval",
        ),
        Column(
            f"delta_minFDE_{k}",
            f"Δ minFDE_{k} vs Traj-LLM [95% CI]",
            rf"$\Delta$minFDE$_{{{k}}}$ [95\% CI]",
            kind="interval",
        ),
        *(secondary if sample_level else []),
    ]


def mean_interval_columns(k: int) -> list[Column]:
    """``minADE_1 [95% CI]`` and ``minADE_K [95% CI]`` (keys ``ci_minADE_1``,
    ``ci_minADE_K``): the row's mean with its bootstrap interval."""
    return [
        Column(
            f"ci_minADE_{kk}",
            f"minADE_{kk} [95% CI]",
            rf"minADE$_{{{kk}}}$ [95\% CI]",
            rank=False,
        )
        for kk in sorted({1, int(k)})
    ]


def stat(results: Iterable[Any], key: str) -> Stat | None:
    """Mean and spread over seeds of ``result.metrics[key]`` (None when no result has it)."""
    values = [float(r.metrics[key]) for r in results if r.metrics.get(key) is not None]
    return Stat.of(values) if values else None


# --------------------------------------------------------------------------- per sample

_FRAMES: dict[tuple[str, float], pd.DataFrame] = {}


def _frame(path: str) -> pd.DataFrame:
    key = (str(Path(path).resolve()), Path(path).stat().st_mtime)
    if key not in _FRAMES:
        _FRAMES[key] = read_per_sample(path)
    return _FRAMES[key]


def _seed(result: Any) -> int | None:
    spec = getattr(result, "spec", None)
    return None if spec is None else int(spec.seed)


def _frames(results: Sequence[Any]) -> tuple[list[int | None], list[pd.DataFrame]] | None:
    """Seeds and per-sample frames of ``results`` sorted by seed; None when any lacks one."""
    if not results or any(getattr(r, "per_sample", None) is None for r in results):
        return None
    if any(not Path(r.per_sample).is_file() for r in results):
        return None
    ordered = sorted(results, key=lambda r: (_seed(r) is None, _seed(r) or 0))
    return [_seed(r) for r in ordered], [_frame(r.per_sample) for r in ordered]


SCENE_COLUMN = "scene_name"
LEVELS = ("scenes", "samples")


def _scenes_of(frame: pd.DataFrame, order: pd.Index, level: str) -> Any:
    """Scene labels of ``order``'s samples for the scene level (None: sample level)."""
    if level not in LEVELS:
        raise ValueError(f"level must be one of {LEVELS}, got {level!r}")
    if level == "samples" or SCENE_COLUMN not in frame.columns:
        return None
    return frame[SCENE_COLUMN].reindex(order).astype(str).to_numpy()


def delta_interval(
    candidate: Sequence[Any],
    reference: Sequence[Any],
    column: str,
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = 0,
    level: str = "scenes",
) -> Interval | None:
    """Paired-bootstrap interval of mean(candidate - reference) for one per-sample column.

    Seeds are paired by value (the candidate and the reference must have the same seeds,
    unless the candidate is a deterministic baseline: one result without ``spec``), samples
    by ``sample_id``. None when per-sample metrics are missing for some result."""
    ref, cand = _frames(reference), _frames(candidate)
    if ref is None or cand is None:
        return None
    ref_seeds, ref_frames = ref
    cand_seeds, cand_frames = cand
    deterministic = len(cand_frames) == 1 and cand_seeds == [None]
    if not deterministic and cand_seeds != ref_seeds:
        raise DataError(
            f"cannot pair {column}: the rows have seeds {cand_seeds} and {ref_seeds}; "
            "rerun the missing seeds"
        )
    where = f"per-sample {column}"
    order = ref_frames[0].index
    e_ref = per_sample_matrix(ref_frames, column, where, order)
    e_cand = per_sample_matrix(cand_frames, column, where, order)
    scenes = _scenes_of(ref_frames[0], order, level)
    return paired_bootstrap(e_cand, e_ref, resamples, seed, scenes=scenes)


def mean_interval(
    results: Sequence[Any],
    column: str,
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = 0,
    level: str = "scenes",
) -> Interval | None:
    """Bootstrap interval of the mean of one per-sample column over the results' seeds
    and samples (and scenes, at ``level="scenes"`` when recorded); None when per-sample
    metrics are missing."""
    found = _frames(results)
    if found is None:
        return None
    frames = found[1]
    values = per_sample_matrix(frames, column, f"per-sample {column}")
    scenes = _scenes_of(frames[0], frames[0].index, level)
    return bootstrap_mean(values, resamples, seed, scenes=scenes)


def interval_scope(intervals: Iterable[Any], resamples: int, seed: int) -> str:
    """What a table's intervals resample, for its notes: ``1000 resamples of the 8
    scenes, the samples within each and the seeds`` (the scene count from the
    intervals; samples and seeds where none records scenes)."""
    scenes = sorted({i.scenes for i in intervals if isinstance(i, Interval) and i.scenes})
    if not scenes:
        what = "samples and seeds (no scene recorded per sample: samples taken as independent)"
    else:
        count = " or ".join(str(n) for n in scenes)
        what = f"the {count} scenes, the samples within each drawn scene and the seeds"
    return f"{resamples} resamples of {what}, generator seed {seed}"


def offroad_floor(results: Iterable[Any]) -> dict[str, float] | None:
    """The ground truth's own off-road rate per location (``gt_offroad`` of the first
    per-sample frame that has it) and ``"all"`` over every sample; None without maps."""
    for result in results:
        path = getattr(result, "per_sample", None)
        if path is None or not Path(path).is_file():
            continue
        frame = _frame(path)
        if "gt_offroad" in frame.columns and "location" in frame.columns:
            floor = {
                str(loc): float(v)
                for loc, v in frame.groupby("location")["gt_offroad"].mean().items()
            }
            floor["all"] = float(frame["gt_offroad"].mean())
            return floor
    return None


def offroad_note(floor: Mapping[str, float] | None, split: str) -> str | None:
    """A table note stating the off-road floor beside the off-road column."""
    if floor is None:
        return None
    parts = ", ".join(f"{loc} {v:.3f}" for loc, v in sorted(floor.items()) if loc != "all")
    return (
        f"Off-road: the fraction of predicted modes not entirely inside the drivable area. "
        f"Its floor, the ground truth's own off-road rate on {split} (incomplete maps put true "
        f"paths outside too): {floor['all']:.3f} overall; per location: {parts}."
    )


# --------------------------------------------------------------------------- run records


_NOT_RECORDED = object()
NO_SELECTION = "none"  # the trainer's select_split value for "no selection split"
UNKNOWN_SELECTION = "(not recorded)"  # selection_split of a run that records none


TOO_SHORT = "too short to tell"  # a run with too few evaluations for the convergence rule


def _recorded_converged(done: RunDone | None, record: RunRecord | None) -> bool | str | None:
    """``DONE.converged``, :data:`TOO_SHORT` when DONE records too few evaluations for the
    rule, else a ``converged`` at the top of config.json (as a stand-in trainer may keep
    it); None when none records a value."""
    if done is not None and done.converged is not None:
        return bool(done.converged)
    if done is not None and (done.convergence or {}).get("too_short"):
        return TOO_SHORT
    value = None if record is None else record.extra.get("converged")
    return None if value is None else bool(value)


def _recorded_selection(done: RunDone | None, record: RunRecord | None) -> Any:
    """The selection split as recorded (a name, None or "none"), else :data:`_NOT_RECORDED`.

    In this order: ``DONE.selection_split`` (when DONE holds the key, null included),
    config.json's ``data.selection_split`` then ``training.selection_split``, then the
    ``select_split`` option (``run.select_split``, else ``run.training.select_split``)."""
    if done is not None and "selection_split" in done.recorded:
        return done.selection_split
    if record is None:
        return _NOT_RECORDED
    for section in (record.data, record.training):
        if "selection_split" in section:
            return section["selection_split"]
    return record.setting("select_split", _NOT_RECORDED)


def run_details(run_dir: Path | str) -> dict[str, Any]:
    """``converged`` (bool or None) and ``selection_split`` (a split name; None = the last
    checkpoint, no selection split) as the run recorded them in DONE / config.json
    (read as :class:`~trajbench.eval.run_record.RunDone` / :class:`~trajbench.eval.run_record.RunRecord`;
    a missing file records nothing, an unreadable one is a DataError naming it); a run
    that records no selection gets :data:`UNKNOWN_SELECTION`."""
    run_dir = Path(run_dir)
    done = RunDone.read(run_dir)
    record = RunRecord.read(run_dir) if (run_dir / CONFIG_FILE).is_file() else None
    selection = _recorded_selection(done, record)
    if selection is _NOT_RECORDED:
        selection = UNKNOWN_SELECTION
    elif selection == NO_SELECTION:  # the trainer's "no selection" value
        selection = None
    return {
        "converged": _recorded_converged(done, record),
        "selection_split": None if selection is None else str(selection),
    }


def converged_text(results: Sequence[Any]) -> str | None:
    """``yes`` (every seed converged), ``no`` / ``no (2 of 3 seeds)``, ``too short to tell``
    (a seed had too few evaluations for the rule), or None (unknown)."""
    flags = [getattr(r, "converged", None) for r in results]
    if not flags or any(f is None for f in flags):
        return None
    short = sum(1 for f in flags if f == TOO_SHORT)
    if short:
        return TOO_SHORT if short == len(flags) else f"{TOO_SHORT} ({short} of {len(flags)} seeds)"
    failed = sum(1 for f in flags if not f)
    if not failed:
        return "yes"
    return "no" if failed == len(flags) else f"no ({failed} of {len(flags)} seeds)"


def selection_text(results: Sequence[Any], report_split: str) -> str:
    """How the runs' checkpoints were chosen, relative to the reported split."""
    splits = sorted({str(getattr(r, "selection_split", None)) for r in results})
    if not results:
        return "no runs"
    if splits == ["None"]:
        return f"last checkpoint, no selection split; reported on {report_split}"
    parts = []
    for split in splits:
        if split == UNKNOWN_SELECTION:
            parts.append("checkpoint selection not recorded by some runs")
        elif split == "None":
            parts.append("last checkpoint (no selection split) for some runs")
        elif split == report_split:
            parts.append(
                f"best checkpoint on {split}, the reported split itself (optimistic: selection "
                "and report share the samples)"
            )
        else:
            parts.append(f"best checkpoint on {split}")
    return "; ".join(parts) + f"; reported on {report_split}"


def frames_of(results: Sequence[Any]) -> list[pd.DataFrame] | None:
    """The per-sample frames of ``results`` in seed order (None when any is missing)."""
    found = _frames(results)
    return None if found is None else found[1]


__all__ = [
    "CONVERGED_NOTE",
    "TOO_SHORT",
    "AV2_NOTE",
    "AV2_TABLE_METRICS",
    "MR_NOTE",
    "av2_metric_columns",
    "av2_metric_keys",
    "has_av2_metrics",
    "TABLE_METRICS",
    "converged_text",
    "delta_columns",
    "delta_interval",
    "frames_of",
    "interval_scope",
    "mean_interval",
    "metric_columns",
    "mean_interval_columns",
    "metric_keys",
    "offroad_floor",
    "offroad_note",
    "run_details",
    "selection_text",
    "stat",
]
