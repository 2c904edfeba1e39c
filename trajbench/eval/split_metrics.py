"""The metrics one evaluated split gets, by what its ground truth and time grid allow.

:func:`split_metrics` takes an evaluation's predictions and the split's targets and
returns the per-sample columns (whose means are the dataset metrics) and a note:

- every split with a ground-truth future: ``{name}_{k}`` of :data:`PER_SAMPLE_METRICS`
  for k in ``ks``
  (:func:`trajbench.eval.metrics.compute_per_sample_metrics`, the nuScenes devkit's
  conventions and the endpoint miss rate);
- on AV2's grid (:data:`trajbench.schema.AV2_GRID`: 10 Hz, 50 + 60 steps) with every
  future complete, also AV2's single-agent ``av2_minADE_k``, ``av2_minFDE_k``,
  ``av2_MR_k`` and ``av2_brier_minFDE_k``
  (:func:`trajbench.eval.av2_metrics.av2_single_agent_per_sample`: the min-FDE mode,
  the probability as predicted), each target on its own;
- a split without any ground-truth future (AV2's ``test``: the future is withheld):
  no metrics, and the note says so; the predictions are still written, for export.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from trajbench import schema
from trajbench.core.arrays import NDArrayAny
from trajbench.eval.av2_metrics import av2_single_agent_per_sample
from trajbench.eval.metrics import compute_per_sample_metrics

PER_SAMPLE_METRICS = ("minADE", "minFDE", "MR_nuscenes", "MR_endpoint", "brier_minFDE")
NO_GROUND_TRUTH = "no metrics: the split has no ground-truth future (predictions only)"


def has_ground_truth(mask: NDArrayAny) -> bool:
    """Whether any target of the split has a valid future step."""
    return bool(np.asarray(mask, bool).any())


def split_metrics(
    trajectories: NDArrayAny,
    probabilities: NDArrayAny,
    future: NDArrayAny,
    mask: NDArrayAny,
    ks: Sequence[int],
    grid: schema.TimeGrid | None,
) -> tuple[dict[str, NDArrayAny], str | None]:
    """(per-sample metric columns [N] by name, a note or None); see the module docstring.

    ``trajectories`` [N, K, F, 2] and ``future`` [N, F, 2] in one frame, ``mask`` [N, F]."""
    if not has_ground_truth(mask):
        return {}, NO_GROUND_TRUTH
    values = compute_per_sample_metrics(trajectories, probabilities, future, mask, ks=ks)
    columns = {f"{name}_{k}": values[f"{name}_{k}"] for k in ks for name in PER_SAMPLE_METRICS}
    if grid != schema.AV2_GRID:
        return columns, None
    incomplete = int((~np.asarray(mask, bool).all(axis=1)).sum())
    if incomplete:
        return columns, (
            f"no av2_* metrics: {incomplete} targets have masked future steps "
            "(AV2 scores complete futures)"
        )
    for k in ks:
        columns.update(av2_single_agent_per_sample(trajectories, probabilities, future, k))
    return columns, None
