"""Per-sample selection-split errors at every evaluation: evidence for choosing a protocol.

A run's ``metrics.json`` keeps the selection split's *mean* metrics per evaluation, which
is enough to pick ``best.pt`` but not to ask how reliable that pick is. This module keeps,
beside it, ``selection_per_sample.npz`` in the run directory:

- ``step`` [E]: the optimizer step of each evaluation (ascending);
- ``sample_id`` [N]: the selection split's samples, in dataset order;
- ``{metric}_{k}`` [E, N] for k in {1, K}: the per-sample values of
  :func:`trajbench.eval.metrics.compute_per_sample_metrics` (row e is evaluation e).

With it a protocol question can be answered on the selection split alone, for example a
split-half test: choose the step s* = argmin_s mean_{i in A} m[s, i] on one half A and
score it, against the last step S, on the other half B (mean_{i in B} m[s*, i] vs
mean_{i in B} m[S, i]). The file is diagnostic output only: nothing reads it while
training, it is not part of the run's identity, and it is rewritten atomically at every
evaluation (on resume, rows after the resumed step are dropped).
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from trajbench.core.errors import DataError
from trajbench.core.io import atomic_write_bytes

FILE_NAME = "selection_per_sample.npz"


class SelectionRecord:
    """The rows of ``selection_per_sample.npz`` for one run, appended per evaluation."""

    def __init__(self, sample_ids: Sequence[str]) -> None:
        self.sample_ids = np.asarray([str(s) for s in sample_ids])
        self.steps: list[int] = []
        self.rows: list[dict[str, np.ndarray]] = []

    @classmethod
    def resume(cls, out: Path, sample_ids: Sequence[str], up_to_step: int) -> SelectionRecord:
        """The record of ``out`` with its rows at steps <= ``up_to_step`` (empty if absent)."""
        record = cls(sample_ids)
        path = out / FILE_NAME
        if not path.is_file():
            return record
        loaded = read_selection_record(path)
        if list(loaded.pop("sample_id")) != list(record.sample_ids):
            return record  # another selection split: start afresh rather than mix rows
        steps = loaded.pop("step")
        for e, step in enumerate(steps):
            if int(step) <= up_to_step:
                record.steps.append(int(step))
                record.rows.append({name: values[e] for name, values in loaded.items()})
        return record

    def append(self, step: int, per_sample: Mapping[str, np.ndarray]) -> None:
        """Add evaluation ``step``'s per-sample values (each [N])."""
        self.steps.append(int(step))
        self.rows.append({name: np.asarray(v, dtype=np.float64) for name, v in per_sample.items()})

    def write(self, out: Path) -> None:
        """Write every row so far to ``out/selection_per_sample.npz``, atomically."""
        arrays: dict[str, np.ndarray] = {
            "step": np.asarray(self.steps, dtype=np.int64),
            "sample_id": self.sample_ids,
        }
        for name in self.rows[0] if self.rows else ():
            arrays[name] = np.stack([row[name] for row in self.rows])
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)  # type: ignore[arg-type]
        atomic_write_bytes(out / FILE_NAME, buffer.getvalue())


def read_selection_record(path: Path) -> dict[str, np.ndarray]:
    """The arrays of a ``selection_per_sample.npz``, or a one-line DataError naming it."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: np.asarray(data[name]) for name in data.files}
    except (OSError, ValueError, KeyError) as exc:
        raise DataError(f"{path}: not a readable selection record ({exc})") from exc
    if "step" not in arrays or "sample_id" not in arrays:
        raise DataError(f"{path}: a selection record needs 'step' and 'sample_id'")
    return arrays


def split_half_gain(
    errors: np.ndarray, scored: np.ndarray, halves: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per half: (gain in ``errors``' metric, gain in ``scored``'s metric) on B of s*_A.

    ``errors`` and ``scored`` are [E, N]; s*_A is chosen on ``errors`` over half A, and both
    gains are mean_B[last] - mean_B[s*_A] (positive: selection beat the last checkpoint).
    """
    evals, n = errors.shape
    if evals < 2 or n < 4:
        raise ValueError(f"need >= 2 evaluations and >= 4 samples, got {errors.shape}")
    rng = np.random.default_rng(seed)
    gains = np.empty(halves)
    gains_scored = np.empty(halves)
    for h in range(halves):
        order = rng.permutation(n)
        a, b = order[: n // 2], order[n // 2 :]
        chosen = int(np.argmin(errors[:, a].mean(axis=1)))
        gains[h] = errors[-1, b].mean() - errors[chosen, b].mean()
        gains_scored[h] = scored[-1, b].mean() - scored[chosen, b].mean()
    return gains, gains_scored


#: Checkpoint-selection criteria that :func:`criterion_errors` can build from a record:
#: ``minADE_K`` (the trainer's), ``minADE_K+minADE_1`` (the set and the top mode with equal
#: weight, both in metres) and ``brier_minFDE_K``.
SELECTION_CRITERIA = ("minADE_K", "minADE_K+minADE_1", "brier_minFDE_K")


def record_k(record: Mapping[str, np.ndarray]) -> int:
    """The record's K: the largest k of its ``minADE_{k}`` arrays (it holds k = 1 and K)."""
    ks = [int(name[len("minADE_") :]) for name in record if name.startswith("minADE_")]
    if not ks:
        raise DataError("a selection record without minADE_{k} arrays")
    return max(ks)


def criterion_errors(record: Mapping[str, np.ndarray], criterion: str) -> np.ndarray:
    """The [E, N] per-sample values of a selection ``criterion`` (lower is better):

    - ``minADE_K``: m[s, i] = minADE_K[s, i];
    - ``minADE_K+minADE_1``: m[s, i] = minADE_K[s, i] + minADE_1[s, i];
    - ``brier_minFDE_K``: m[s, i] = brier_minFDE_K[s, i].

    Since the split-half pick minimises the mean over a half, a sum criterion picks the
    checkpoint with the lowest sum of the two half means.
    """
    k = record_k(record)
    parts = {
        "minADE_K": [f"minADE_{k}"],
        "minADE_K+minADE_1": [f"minADE_{k}", "minADE_1"],
        "brier_minFDE_K": [f"brier_minFDE_{k}"],
    }.get(criterion)
    if parts is None:
        raise ValueError(
            f"unknown selection criterion {criterion!r}; choose one of {SELECTION_CRITERIA}"
        )
    missing = [name for name in parts if name not in record]
    if missing:
        raise DataError(f"the selection record has no {missing} for criterion {criterion!r}")
    return np.sum([np.asarray(record[name], dtype=np.float64) for name in parts], axis=0)
