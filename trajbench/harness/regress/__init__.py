"""The metric regression check: a fixed tiny run on fixed synthetic data, compared with
the committed baseline (``leaderboards/regression.json``).

What is measured (everything fixed by :class:`RegressConfig`, stored in the baseline):

1. a synthetic nuScenes-format dataroot (:mod:`trajbench.converters.synthetic`, ``scenes`` scenes,
   ``synth_seed``) converted by the nuScenes converter into a temporary shard folder;
2. Traj-LLM (``variant``, K = ``k``) trained once per seed in ``seeds`` with ``training``
   (a :class:`~trajbench.harness.options.TrainingOptions`: preset, step budget, batch, caps...)
   on a nested ``fraction`` of its train split, each run evaluated (last checkpoint) on
   its report split (``val_split``);
3. the non-learned ``baselines`` evaluated on the same ``val_split``.

Every metric is named ``<what>/<metric>``, e.g. ``trajllm_full/minADE_5`` or
``baseline_constant_velocity/minFDE_5``. Lower is better for all of them.

What is checked (:func:`checked_metrics`; the official definitions of
:mod:`trajbench.eval.metrics`): only numbers that a planted regression moves past their
tolerance (``tests/test_regress.py`` plants one in the model and one in the baselines).

- Traj-LLM and each baseline: ``minADE_K``, ``minFDE_K``, ``brier_minFDE_K``.
- Traj-LLM's value is the mean over the ``n`` check seeds (:func:`seed_mean`):
  ``m = (1/n) * sum_s m_s``; the per-seed values are stored in the baseline
  (``per_seed``). The baselines are deterministic: one evaluation, exact numbers.

Why several seeds: a Traj-LLM run is chaotic in float round-off. The same code with
``--threads 2`` instead of 1 (another summation order, nothing else) moved one seed's
minFDE_5 by 0.16 m, and round-off-neutral code changes moved minADE_5 from 2.36 to
3.17 m. Such a change acts on the run like a change of seed, so one seed's number can
only be checked to within the seed-to-seed spread, which is far above a fixed 2 cm.

Left out, with the values that show why (35 val samples; Traj-LLM after 8 / 160 / 320
steps, measured on 2026-12-15):

- ``MR_nuscenes`` everywhere and the baselines' ``MR_endpoint_K`` sit at or within one
  sample of 1.0 (1.0, 0.97 = 34 of 35), where a worse value cannot exceed ``baseline +
  tolerance``: they could never fail. On these intersection scenes a constant-velocity or
  lane-following endpoint is a median 22 m off, and a tiny model keeps all 12 steps of a
  mode within 2 m on one sample at most.
- Traj-LLM's ``MR_endpoint_K`` moves by about one sample per doubling of the budget
  (0.74 / 0.71 / 0.63): a model trained for 8 steps instead of 160 is within its
  tolerance (one sample, 0.029) of the baseline, so it cannot catch a broken training run.
- Traj-LLM's k = 1 numbers (most probable mode) do not improve with training at a
  CI-sized budget: minADE_1 6.32 / 7.64 / 6.23 m, minFDE_1 9.48 / 9.66 / 12.24 m. The mode
  probabilities have not learned yet, so a change moves these either way, and a broken
  training run reads as "better".

The miss-rate and top-1 code is checked by ``tests/test_metrics.py``. ``--update``
refuses a baseline with a checked miss rate that could never fail (:func:`unfailable`).

Tolerance. With ``b`` the baseline and ``m`` the measured value, the fixed floor
``abs + rel * |b|`` from the baseline's ``tolerance`` = {``abs``, ``rel``} for that
metric's kind (``distance`` in metres for minADE / minFDE / Brier-minFDE, ``rate`` for
miss rates), and, for Traj-LLM's metrics only, the spread term measured at ``--update``
(:func:`spread_tolerance`, stored in the baseline's ``spread``)::

    sd      = sample standard deviation (ddof 1) of the per-seed values over the
              S = len(spread_seeds) seeds trained at --update (they include the n check
              seeds; the others are trained at record time only)
    allowed = abs + rel * |b|                               (baselines: exact numbers)
    allowed = max(abs + rel * |b|, z * sd * sqrt(2 / n))    (Traj-LLM, z = 3, n = len(seeds))
    worse   iff m > b + allowed      -> exit status 1, a table of what got worse
    better  iff m < b - allowed      -> exit status 0, and a hint to run --update

``sqrt(2 / n)``: a round-off change gives a fresh mean of n seeds, and the difference of
two independent means of n has the standard deviation ``sd * sqrt(2 / n)``. With z = 3 a
pure round-off change fails one metric with probability 0.13 % if ``sd`` were exact, and
about 1 % (Student t, S - 1 = 7 degrees of freedom) with ``sd`` estimated from 8 seeds.
A real regression of ``d`` metres is caught with probability about
``Phi((d - allowed) / (sd * sqrt(2 / n)))``: one half at ``d = allowed``, 98 % at
``d = allowed * 5 / 3``. So ``allowed`` is the smallest change the check claims to detect.

The floor absorbs floating-point differences between machines for the exact numbers
(training runs with ``threads`` torch threads, one by default: a tiny model is fastest
that way on a 2-core machine, busy or not); a real change of the baselines, the metrics,
the converter or the data generator moves the numbers by more. When the data itself
changed (the converted manifest's fingerprint differs from the baseline's) the report
says so.

Baseline format (:data:`BASELINE_FORMAT` = 1): ``config`` (with ``seeds`` and
``spread_seeds``), ``tolerance`` (the floor), ``spread`` (``z``, ``n``, ``seeds``, ``sd``
and ``allowed`` by metric), ``metrics`` (Traj-LLM: the mean over ``seeds``), ``per_seed``
(every spread seed's Traj-LLM values).

Modules: :mod:`.config` (the fixed settings and the checked names), :mod:`.spread` (the
seed mean and the measured tolerance), :mod:`.measurement` (one measurement),
:mod:`.compare` (against the baseline, the table) and :mod:`.baseline` (the baseline
file).
"""

from trajbench.harness.regress.baseline import (
    baseline_payload,
    check_model_identity,
    load_baseline,
    model_identity,
    write_baseline,
)
from trajbench.harness.regress.compare import Comparison, compare, failed, render, unfailable
from trajbench.harness.regress.config import (
    BASELINE_FORMAT,
    CHECKED_METRICS,
    DEFAULT_BASELINE,
    DEFAULT_TOLERANCE,
    SPREAD_Z,
    UPDATE_COMMAND,
    RegressConfig,
    checked_metrics,
    metric_kind,
    regress_training,
)
from trajbench.harness.regress.measurement import Measurement, make_data, measure
from trajbench.harness.regress.spread import seed_mean, spread_tolerance

__all__ = [
    "BASELINE_FORMAT",
    "CHECKED_METRICS",
    "DEFAULT_BASELINE",
    "DEFAULT_TOLERANCE",
    "SPREAD_Z",
    "UPDATE_COMMAND",
    "Comparison",
    "Measurement",
    "RegressConfig",
    "baseline_payload",
    "check_model_identity",
    "checked_metrics",
    "compare",
    "failed",
    "load_baseline",
    "make_data",
    "measure",
    "metric_kind",
    "model_identity",
    "regress_training",
    "render",
    "seed_mean",
    "spread_tolerance",
    "unfailable",
    "write_baseline",
]
