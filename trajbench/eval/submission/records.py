"""Predictions aligned to a :class:`~trajbench.eval.submission.truth.GroundTruth`, and
the groups of equal mode counts the metric functions take.

A submission may give different targets different numbers of modes K (the nuScenes
devkit accepts that); the metric functions take one [B, K, F, 2] array, so targets are
scored in groups of equal K and the per-target values put back in the truth's order.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from trajbench.core.arrays import NDArrayAny


@dataclass(frozen=True)
class AlignedPredictions:
    """Per target of the truth, in its order: trajectories [K_i, F, 2] (global) and
    probabilities [K_i]."""

    trajectories: list[NDArrayAny] = field(repr=False)
    probabilities: list[NDArrayAny] = field(repr=False)

    @property
    def mode_counts(self) -> NDArrayAny:
        return np.array([len(p) for p in self.probabilities], dtype=np.int64)

    def groups(self) -> list[tuple[NDArrayAny, NDArrayAny, NDArrayAny]]:
        """(target indices [B], trajectories [B, K, F, 2], probabilities [B, K]) per K."""
        counts = self.mode_counts
        out = []
        for k in sorted(set(counts.tolist())):
            rows = np.flatnonzero(counts == k)
            out.append(
                (
                    rows,
                    np.stack([self.trajectories[i] for i in rows]),
                    np.stack([self.probabilities[i] for i in rows]),
                )
            )
        return out


def scatter(
    groups: Sequence[tuple[NDArrayAny, dict[str, NDArrayAny]]], size: int
) -> dict[str, NDArrayAny]:
    """Per-group per-target values back into arrays [size] (every group has every name)."""
    out: dict[str, NDArrayAny] = {}
    for rows, values in groups:
        for name, value in values.items():
            out.setdefault(name, np.full(size, np.nan))[rows] = value
    return out
