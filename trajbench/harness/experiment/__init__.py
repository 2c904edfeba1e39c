"""Training and evaluation runs: one :class:`RunConfig` in, one run directory out.

A run trains for a budget of optimizer steps (:class:`trajbench.harness.options.TrainingOptions`),
evaluates on its selection split every ``eval_every`` steps and reports a split it was
not selected on. A run directory holds everything needed to trust and reproduce a number::

    RUN/
      config.json            resolved RunConfig (per-run fields + training options), model
                             config, backbone label, data source (manifest), the train /
                             selection / report splits, sample counts, git commit
      env.json               python / torch / numpy versions, platform, device, threads
      metrics.csv            one row per evaluation: step, epoch, lr, train losses since
                             the previous evaluation, selection-split metrics, seconds
      metrics.json           the same rows ("evaluations") plus the best step
      tensorboard/           the same numbers as TensorBoard events, when the optional
                             tensorboard package is installed (:mod:`~.events`)
      checkpoints/last.pt    model, optimizer, grad scaler, step, RNG states, history
      checkpoints/best.pt    the reported model: lowest selection minADE_k (or, without a
                             selection split, the final model)
      DONE                   json: reported step and metrics, converged, splits (last)
      selection_per_sample.npz  per-sample selection-split metrics (k = 1, K) at every
                             evaluation: diagnostics for protocol choices
      predictions_<split>.parquet, metrics_<split>.json   written by :func:`evaluate`

Every file is written atomically (temporary name + rename) and only by rank 0.
Checkpoints hold only tensors and primitive containers, so they load with
``torch.load(path, weights_only=True)``.

Reproducibility. The model is initialised after ``torch.manual_seed(seed)``. Epoch
``e`` (0-based; ``ceil(n / batch)`` steps) draws its data order and re-seeds torch /
numpy / python from ``numpy.random.SeedSequence([seed, e])`` at its first step, so
each epoch is a function of the config alone. Together with the optimizer state in
``last.pt`` (written at every evaluation, after metrics.json) this makes a run resumed
from any evaluation, mid-epoch included, end bit-for-bit where an uninterrupted one
does (on CPU, same thread count). The RNG states at each evaluation are stored too and
restored on resume.

Distributed. Under ``torchrun`` (``RANK`` / ``WORLD_SIZE`` set, world > 1) the process
group is initialised (gloo on CPU, nccl on CUDA), the loss is computed through
:class:`~torch.nn.parallel.DistributedDataParallel`, each rank takes every
``world``-th index of the epoch's (padded) permutation, and ``batch_size`` is the
global batch: each rank gets ``ceil(batch_size / world)`` samples per step.
Validation, checkpoints and files are rank 0's; the other ranks wait at a barrier.

Modules: :mod:`~trajbench.harness.experiment.config` (RunConfig), :mod:`~.models` (model
factories), :mod:`~.validation` (checks before a run), :mod:`~.runtime` (determinism,
distributed, epoch seeding), :mod:`~.checkpoint`, :mod:`~.rundir` (the run directory
and its records, :mod:`trajbench.eval.run_record`), :mod:`~.loop` (:func:`train`),
:mod:`~.run_check` (a run folder checked before evaluation) and :mod:`~.evaluate_run`
(:func:`evaluate`).
"""

from trajbench.eval.run_record import DONE_FILE, RunDone, RunRecord, recorded_setting
from trajbench.harness.experiment.checkpoint import (
    CHECKPOINT_FORMAT,
    checkpoint_weights,
    frozen_parameter_names,
    load_checkpoint,
    load_weights,
    weights_digest,
)
from trajbench.harness.experiment.config import LR_SCHEDULES, MODELS, PRESETS, VARIANTS, RunConfig
from trajbench.harness.experiment.evaluate_run import evaluate, load_run_model
from trajbench.harness.experiment.loop import predict_dataset, train
from trajbench.harness.experiment.models import BuiltModel, ModelFactory, register_model
from trajbench.harness.experiment.runtime import epoch_indices
from trajbench.harness.experiment.validation import resolve_device, validate_config
from trajbench.harness.options import Splits, check_disjoint, resolve_splits

__all__ = [
    "CHECKPOINT_FORMAT",
    "DONE_FILE",
    "LR_SCHEDULES",
    "MODELS",
    "PRESETS",
    "VARIANTS",
    "BuiltModel",
    "ModelFactory",
    "RunConfig",
    "RunDone",
    "RunRecord",
    "Splits",
    "check_disjoint",
    "checkpoint_weights",
    "epoch_indices",
    "evaluate",
    "frozen_parameter_names",
    "load_checkpoint",
    "load_run_model",
    "load_weights",
    "predict_dataset",
    "recorded_setting",
    "register_model",
    "resolve_device",
    "resolve_splits",
    "train",
    "validate_config",
    "weights_digest",
]
