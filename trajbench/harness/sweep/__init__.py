"""Ablation and few-shot sweeps: plan runs, train/evaluate them (reusing finished ones),
evaluate the baselines on the same split, and write the paper's tables and curves.

Layout of a sweep's output folder ``OUT``::

    OUT/runs/<preset>-<settings hash>/<model>-<variant>-k<K>-f<fraction>-s<seed>/
                                  one trainer run dir each (config.json, DONE, metrics_*);
                                  a Traj-LLM run with --model-option ends in -mo<hash>
    OUT/baselines/<val split>/<name>-k<K>.json   baseline metrics on the val split
    OUT/tables/ablation_k<K>.{md,csv,json,tex}   Tables V / VI
    OUT/tables/fewshot_k<K>.{md,csv,json,tex}    Tables VII / VIII
    OUT/figures/fewshot_k<K>.{png,svg}           few-shot curves
    OUT/ablation_runs.json, OUT/fewshot_runs.json  every run's metrics, per seed

The settings hash covers everything that changes what a run learns (data folder,
splits, preset, step budget, batch size, lr, schedule, caps, backbone...), so a run directory is reused only
for the same settings: a sweep that was interrupted continues where it stopped, and
an ablation and a few-shot sweep written to the same ``OUT`` share their full-data
runs. A run counts as finished only when its ``DONE`` file exists. The Traj-LLM model
options (:mod:`~trajbench.harness.sweep.model_options`) are not in the settings hash but in the
Traj-LLM run names, so the LSTM's runs are shared by sweeps that differ only in them.

Spread over seeds is the sample standard deviation (ddof = 1); with one seed there is
no spread and none is printed.

Modules: :mod:`~trajbench.harness.sweep.settings` (settings, run specs and results, ratios),
:mod:`~.runs` (running and reusing runs), :mod:`~.baseline_eval` (the baselines),
:mod:`~.describe` (parameters, backbone, provenance), :mod:`~.study` (what both studies
share), :mod:`~.ablation` (Tables V / VI), :mod:`~.fewshot` (Tables VII / VIII and the
curves), :mod:`~.synthetic` (the synthetic data recipe) and :mod:`~.demo`.
"""

from trajbench.harness.sweep.ablation import AblationConfig, ablation_table, run_ablation
from trajbench.harness.sweep.baseline_eval import (
    BaselineResult,
    default_baselines,
    evaluate_baselines,
    evaluate_predictor,
    is_oracle,
    sweep_caps,
)
from trajbench.harness.sweep.demo import DemoConfig, DemoOutcome, demo_data, demo_training, run_demo
from trajbench.harness.sweep.describe import backbone_text, make_provenance, trainable_parameters
from trajbench.harness.sweep.fewshot import FewshotConfig, fewshot_table, run_fewshot
from trajbench.harness.sweep.runs import ExperimentRunner, Runner, execute_runs, pick_metrics
from trajbench.harness.sweep.settings import (
    LEARNED_BASELINES,
    METRICS,
    VARIANT_LABELS,
    VARIANT_PARTS,
    VARIANTS,
    RunResult,
    RunSpec,
    SweepSettings,
    parse_ratios,
    resolve_splits,
    run_name,
    split_size,
)
from trajbench.harness.sweep.study import (
    GROUPS,
    BootstrapSettings,
    SweepOutcome,
    _prepare,  # noqa: F401 - the tests prepare settings the way the sweeps do
    check_batches_fit,
    print_outcome,
    write_runs,
)
from trajbench.harness.sweep.synthetic import synthetic_shards

__all__ = [
    "GROUPS",
    "LEARNED_BASELINES",
    "METRICS",
    "VARIANTS",
    "VARIANT_LABELS",
    "VARIANT_PARTS",
    "AblationConfig",
    "BaselineResult",
    "BootstrapSettings",
    "DemoConfig",
    "DemoOutcome",
    "ExperimentRunner",
    "FewshotConfig",
    "RunResult",
    "RunSpec",
    "Runner",
    "SweepOutcome",
    "SweepSettings",
    "ablation_table",
    "backbone_text",
    "check_batches_fit",
    "default_baselines",
    "demo_data",
    "demo_training",
    "evaluate_baselines",
    "evaluate_predictor",
    "execute_runs",
    "fewshot_table",
    "is_oracle",
    "make_provenance",
    "parse_ratios",
    "pick_metrics",
    "print_outcome",
    "resolve_splits",
    "run_ablation",
    "run_demo",
    "run_fewshot",
    "run_name",
    "split_size",
    "sweep_caps",
    "synthetic_shards",
    "trainable_parameters",
    "write_runs",
]
