"""One evaluation loop for trained models and baselines alike.

:func:`evaluate_predictor` runs any predictor (an object with
``predict(batch, num_modes) -> trajbench.interface.Prediction``: a trained model, a
baseline) over one split of a shard folder, with the given caps on agents and lane
segments per sample, and returns an :class:`EvalResult`: the dataset metrics at
k = 1 and k = K (:func:`trajbench.eval.metrics.compute_metrics`) and a per-sample table
whose column means are exactly those metrics.

Per-sample columns (pandas, index ``sample_id``, in split order), for each k in {1, K}
(``top_k`` = the k most probable modes, :mod:`trajbench.eval.metrics`):

- ``minADE_k``, ``minFDE_k``: least ADE / FDE over the top-k modes;
- ``MR_nuscenes_k``: 1.0 iff every top-k mode has a pointwise error >= 2 m at some
  step (the devkit's ``MissRateTopK_2``);
- ``MR_endpoint_k``: 1.0 iff the minFDE mode's final error > 2 m;
- ``brier_minFDE_k``: minFDE_k + (1 - p~_best)^2;

plus ``location``, ``scene_name`` (the scene the sample was cut from: the unit of the
scene-level bootstrap) and, when every location has ``maps/<location>.drivable.wkb``,
``offroad`` (the fraction of the K modes not entirely inside the drivable area) and
``gt_offroad`` (1.0 iff the ground-truth future itself leaves it: the off-road
*floor*, which an incomplete map makes non-zero).

:func:`trajbench.harness.experiment.evaluate` evaluates a run directory with the caps
recorded in its config through :func:`evaluate_dataset` and
writes ``predictions_<split>.parquet``, ``per_sample_<split>.parquet`` and (last, as the
commit point) ``metrics_<split>.json``, each atomically with :func:`write_run_outputs`.
Before predicting it checks that the shards match the run's (frame, lane segment
points, history / future steps, schema version: :func:`check_shards_match`) and
refuses a mismatch. (:func:`trajbench.harness.experiment.evaluate` lives in the harness layer,
since it rebuilds models from checkpoints; this package stays below it.)

Modules: :mod:`.predict` (predicting a split, its ground truth, the global frame),
:mod:`.offroad` (the off-road rate and floor), :mod:`.loop` (:class:`EvalResult` and the
loop), :mod:`.outputs` (a run's evaluation files), :mod:`.shard_check` (shards against a
run's) and :mod:`.seeds` (per-sample metrics of several seeds).
"""

from trajbench.eval.evaluation.loop import EvalResult, evaluate_dataset, evaluate_predictor
from trajbench.eval.evaluation.offroad import _hold_last_valid as _hold_last_valid
from trajbench.eval.evaluation.offroad import offroad_summary
from trajbench.eval.evaluation.outputs import (
    available_splits,
    json_ready,
    predictions_table,
    read_per_sample,
    run_outputs,
    write_parquet,
    write_run_outputs,
)
from trajbench.eval.evaluation.predict import global_trajectories, predict_dataset, targets
from trajbench.eval.evaluation.seeds import per_sample_matrix
from trajbench.eval.evaluation.shard_check import (
    SHARD_PROPERTIES,
    check_shards_match,
    shard_properties,
)
from trajbench.eval.split_metrics import PER_SAMPLE_METRICS as PER_SAMPLE_METRICS

__all__ = [
    "PER_SAMPLE_METRICS",
    "SHARD_PROPERTIES",
    "EvalResult",
    "available_splits",
    "check_shards_match",
    "evaluate_dataset",
    "evaluate_predictor",
    "global_trajectories",
    "json_ready",
    "offroad_summary",
    "per_sample_matrix",
    "predict_dataset",
    "predictions_table",
    "read_per_sample",
    "run_outputs",
    "shard_properties",
    "targets",
    "write_parquet",
    "write_run_outputs",
]
