"""Can the selection split pick checkpoints? A split-half test on the selection split alone.

Reads ``selection_per_sample.npz`` (:mod:`trajbench.harness.experiment.selection_record`) of every
finished run under the given folders and asks, without looking at the reported split,
whether choosing the checkpoint on the selection split beats simply taking the last one.

For a run with per-sample selection errors m[s, i] (evaluation s, sample i; minADE_K) and
R seeded random halves (A, B) of its N samples:

    s*_A   = argmin_s mean_{i in A} m[s, i]            (first on ties, as the trainer)
    gain_B = mean_{i in B} m[S, i] - mean_{i in B} m[s*_A, i]   (S = the last evaluation)

gain_B > 0 means selecting on A helped on held-out B; the run's figure is the mean gain
over the R halves and the share of halves where it was positive. The same s*_A is also
scored with minADE_1 on B. Two biases pull in opposite directions and are printed with the
result: a half has half the samples of the real selection split (noisier picks, against
selection), and both halves come from the same scenes (correlated halves, in favour of
selection).

With ``--criteria``, the same halves also compare selection criteria
(:data:`trajbench.harness.experiment.selection_record.SELECTION_CRITERIA`): for each criterion c,
s*_A = argmin_s mean_{i in A} c[s, i], scored on B in minADE_K and in minADE_1 against the
last evaluation. Every criterion sees the same R halves of a run (one seed), so their
gains are paired.

Usage::

    python scripts/selection_evidence.py RUNS_DIR [RUNS_DIR ...] [--halves 1000] [--seed 0]
        [--criteria minADE_K minADE_K+minADE_1 brier_minFDE_K] [--out FILE.md]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from trajbench.eval.run_record import is_finished
from trajbench.harness.experiment.selection_record import (
    FILE_NAME,
    SELECTION_CRITERIA,
    criterion_errors,
    read_selection_record,
    record_k,
    split_half_gain,
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--halves", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--criteria", nargs="+", choices=SELECTION_CRITERIA, default=[])
    args = parser.parse_args(argv)
    records = sorted(
        p for folder in args.runs for p in folder.rglob(FILE_NAME) if is_finished(p.parent)
    )
    if not records:
        print(f"no finished run with {FILE_NAME} under {args.runs}", file=sys.stderr)
        return 2
    lines = [
        "| run | K | N | evals | full-split pick (step) | gain_B minADE_K | P(gain>0) "
        "| gain_B minADE_1 |",
        "| :--- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    all_gains: list[float] = []
    all_gains_1: list[float] = []
    by_criterion: dict[str, list[tuple[float, float]]] = {c: [] for c in args.criteria}
    for path in records:
        record = read_selection_record(path)
        k = record_k(record)
        key = f"minADE_{k}"
        for criterion in args.criteria:
            chooser = criterion_errors(record, criterion)
            _, gain_k = split_half_gain(chooser, record[key], args.halves, args.seed)
            _, gain_1 = split_half_gain(chooser, record["minADE_1"], args.halves, args.seed)
            by_criterion[criterion].append((float(gain_k.mean()), float(gain_1.mean())))
        errors, top1 = record[key], record["minADE_1"]
        gains, gains_1 = split_half_gain(errors, top1, args.halves, args.seed)
        full_pick = int(record["step"][int(np.argmin(errors.mean(axis=1)))])
        all_gains.append(float(gains.mean()))
        all_gains_1.append(float(gains_1.mean()))
        lines.append(
            f"| {path.parent.name} | {k} | {errors.shape[1]} "
            f"| {errors.shape[0]} | {full_pick} | {gains.mean():+.3f} "
            f"| {(gains > 0).mean():.2f} | {gains_1.mean():+.3f} |"
        )
    g, g1 = np.asarray(all_gains), np.asarray(all_gains_1)
    lines += [
        "",
        f"Over {len(g)} runs: mean gain_B minADE_K {g.mean():+.3f} m "
        f"(runs with a positive mean gain: {(g > 0).sum()}/{len(g)}), "
        f"minADE_1 {g1.mean():+.3f} m; {args.halves} seeded halves per run (seed {args.seed}).",
        "Positive = choosing the checkpoint on half A beat the last checkpoint on half B.",
        "Biases: halves are half the selection split (against selection); halves share "
        "scenes (for selection).",
    ]
    if by_criterion:
        lines += [
            "",
            "Selection criteria on the same halves (mean over runs of each run's mean gain_B "
            "against the last checkpoint; runs with a positive gain in brackets):",
            "",
            "| criterion | gain_B minADE_K | gain_B minADE_1 |",
            "| :--- | ---: | ---: |",
        ]
        for criterion, pairs in by_criterion.items():
            gk = np.asarray([p[0] for p in pairs])
            g1 = np.asarray([p[1] for p in pairs])
            lines.append(
                f"| {criterion} | {gk.mean():+.3f} ({(gk > 0).sum()}/{len(gk)}) "
                f"| {g1.mean():+.3f} ({(g1 > 0).sum()}/{len(g1)}) |"
            )
    text = "\n".join(lines) + "\n"
    if args.out is not None:
        args.out.write_text(text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
