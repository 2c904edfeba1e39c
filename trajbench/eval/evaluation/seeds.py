"""Per-sample metrics of several runs (one per seed) side by side: :func:`per_sample_matrix`."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from trajbench.core.arrays import NDArrayAny
from trajbench.core.errors import DataError


def per_sample_matrix(
    frames: Sequence[pd.DataFrame],
    column: str,
    where: str = "per-sample metrics",
    order: pd.Index | None = None,
) -> NDArrayAny:
    """Stack one column of several per-sample frames (one per seed) into [S, N], rows in
    the given order, columns in ``order`` (default: the first frame's sample order).
    Every frame must hold the same samples."""
    if not frames:
        raise ValueError("per_sample_matrix needs at least one frame")
    if order is None:
        order = frames[0].index
    rows = []
    for frame in frames:
        if column not in frame.columns:
            raise DataError(f"{where}: no column {column!r} (have {sorted(frame.columns)})")
        if len(frame.index) != len(order) or not frame.index.isin(order).all():
            raise DataError(f"{where}: the runs were evaluated on different samples")
        rows.append(frame[column].reindex(order).to_numpy(np.float64))
    return np.stack(rows)
