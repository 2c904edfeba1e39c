"""Write the scene folds' shard folders exactly as ``trajbench ablate --folds N`` does,
without training anything.

    python leaderboards/checkpoints/fold_shards.py --shards data/real-mini \\
        --out results/published --folds 4 --fold-seed 0

Writes ``OUT/folds/fold-<f>/shards`` for every fold (train, train_val = the selection
scene, val = the fold's own scenes, the maps, a manifest that records the fold) with
:func:`trajbench.harness.sweep.folds.prepare_folds`, the function ``ablate`` and
``fewshot`` call before their runs; a folder already written by the same plan is kept.
The splits the folds share are the shards' default train, selection and report splits
(``train``, ``train_val``, ``val``), as in an ``ablate --folds`` without split flags.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from trajbench.harness.options import TrainingOptions
from trajbench.harness.sweep.folds import FoldSettings, prepare_folds
from trajbench.harness.sweep.settings import SweepSettings


def write_folds(shards: Path, out: Path, folds: int = 4, fold_seed: int = 0) -> list[Path]:
    """Every fold's shard folder under ``out`` (module doc), in fold order."""
    settings = SweepSettings(shards=Path(shards), out=Path(out), training=TrainingOptions())
    plan, per_fold = prepare_folds(settings, FoldSettings(folds, fold_seed))
    for fold in plan.folds:
        print(fold.describe())
    return [Path(s.shards) for s in per_fold]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--shards", type=Path, required=True, help="The converted shards.")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--folds", type=int, default=4)
    parser.add_argument("--fold-seed", type=int, default=0)
    args = parser.parse_args()
    for root in write_folds(args.shards, args.out, args.folds, args.fold_seed):
        print(root)


if __name__ == "__main__":
    main()
