"""Score a submission file of either format against the ground truth in the shards."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from trajbench.core.errors import ConfigError, DataError
from trajbench.eval.metrics import METRIC_CONVENTIONS
from trajbench.eval.submission.av2 import score_av2
from trajbench.eval.submission.nuscenes import score_nuscenes
from trajbench.eval.submission.truth import GroundTruth

SUFFIX_FORMATS = {".json": "nuscenes", ".parquet": "av2"}


def submission_format(path: Path | str, fmt: str | None = None) -> str:
    """``fmt`` if given, else from the suffix: ``.json`` nuScenes, ``.parquet`` AV2."""
    if fmt is not None:
        if fmt not in SUFFIX_FORMATS.values():
            raise ConfigError(f"unknown format {fmt!r}; known: nuscenes, av2")
        return fmt
    suffix = Path(path).suffix.lower()
    if suffix not in SUFFIX_FORMATS:
        raise ConfigError(f"{path}: cannot tell the format from {suffix!r}; pass --format")
    return SUFFIX_FORMATS[suffix]


def convention(name: str) -> str:
    """The label of ``{metric}_{k}`` naming its convention (:data:`METRIC_CONVENTIONS`)."""
    base, _, k = name.rpartition("_")
    label = METRIC_CONVENTIONS.get(base)
    return f"{label} (k = {k})" if label else name


def score_file(
    path: Path | str, shards: Path | str, split: str, fmt: str | None = None
) -> dict[str, Any]:
    """Scores of ``path`` against ``shards``/``split`` (see :func:`score_nuscenes`,
    :func:`score_av2`), with each metric's convention and where the truth came from."""
    chosen = submission_format(path, fmt)
    truth = GroundTruth.from_shards(shards, split)
    if not truth.mask.any():
        raise DataError(
            f"{truth.where}: the split has no ground truth (every target's future is masked, "
            "as in AV2's test split); nothing to score against"
        )
    scores = score_nuscenes(path, truth) if chosen == "nuscenes" else score_av2(path, truth)
    scores["file"] = str(path)
    scores["shards"] = str(Path(shards).resolve())
    scores["split"] = split
    scores["conventions"] = {name: convention(name) for name in scores["metrics"]}
    return scores
