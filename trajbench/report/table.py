"""The table model: :class:`Table` = :class:`Column` specs + :class:`Row` values.

Metric cells are :class:`Stat` (mean, sample standard deviation over seeds, count), plain
floats (published numbers), or ``None`` (not available, printed ``-``); interval cells
are :class:`~trajbench.eval.bootstrap.Interval` (columns of kind ``interval``, never ranked).

Highlighting (:meth:`Table.highlights`) follows the paper: in every ranked column the
best value is bold and the second best underlined; **lower is better for every metric**
(minADE, minFDE, MR, Brier-minFDE, parameters are never ranked). Values are compared at
the precision they are printed with, so two cells that read the same are highlighted the
same. Rows with ``rank=False`` (an oracle, a published reference) are printed but never
highlighted and never take a rank from a fair competitor.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from trajbench.eval.provenance import Provenance

CellKind = Literal["text", "check", "int", "params", "metric", "interval"]


@dataclass(frozen=True)
class Stat:
    """A metric over seeds: ``mean``, sample std (ddof=1; ``None`` when n == 1), ``n``."""

    mean: float
    std: float | None
    n: int

    @classmethod
    def of(cls, values: Sequence[float]) -> Stat:
        """mean = sum(v)/n, std = sqrt(sum((v - mean)^2) / (n - 1)) for n >= 2."""
        if not values:
            raise ValueError("Stat.of needs at least one value")
        array = np.asarray(values, dtype=np.float64)
        std = float(array.std(ddof=1)) if array.size > 1 else None
        return cls(mean=float(array.mean()), std=std, n=int(array.size))


@dataclass(frozen=True)
class Column:
    """One table column. ``group`` separates this project's numbers from the paper's."""

    key: str
    header: str
    latex: str | None = None
    kind: CellKind = "metric"
    group: str = "measured"
    decimals: int = 3
    rank: bool = True

    @property
    def ranked(self) -> bool:
        return self.rank and self.kind == "metric"


@dataclass
class Row:
    cells: dict[str, Any]
    rank: bool = True


@dataclass
class Table:
    """A result table; ``name`` is the file stem, ``label`` the LaTeX label."""

    name: str
    title: str
    columns: list[Column]
    rows: list[Row]
    provenance: Provenance
    notes: list[str] = field(default_factory=list)
    label: str = ""
    groups: dict[str, str] = field(default_factory=dict)  # group key -> heading

    def column(self, key: str) -> Column:
        for c in self.columns:
            if c.key == key:
                return c
        raise KeyError(key)

    def highlights(self) -> dict[str, dict[int, str]]:
        """For each ranked column: row index -> ``"best"`` | ``"second"``.

        Values are compared rounded to the column's printed decimals (lower is better);
        all rows sharing the best printed value are ``best``, those sharing the next
        distinct value ``second``. Rows with ``rank=False`` are skipped.
        """
        marks: dict[str, dict[int, str]] = {}
        for c in self.columns:
            if not c.ranked:
                continue
            values: list[tuple[float, int]] = []
            for i, row in enumerate(self.rows):
                value = _mean_of(row.cells.get(c.key))
                if row.rank and value is not None and math.isfinite(value):
                    values.append((round(value, c.decimals), i))
            distinct = sorted({v for v, _ in values})
            column_marks: dict[int, str] = {}
            for v, i in values:
                if v == distinct[0]:
                    column_marks[i] = "best"
                elif len(distinct) > 1 and v == distinct[1]:
                    column_marks[i] = "second"
            marks[c.key] = column_marks
        return marks


def _mean_of(value: Any) -> float | None:
    if isinstance(value, Stat):
        return value.mean
    if isinstance(value, bool) or value is None:
        return None
    if isinstance(value, (int, float)):
        return float(value)
    return None


def format_params(count: int | float | None) -> str:
    """Parameter counts as the paper prints them: ``7.72M``, ``12.3K``, ``512``."""
    if count is None:
        return "-"
    n = float(count)
    if n >= 1e6:
        return f"{n / 1e6:.2f}M"
    if n >= 1e3:
        return f"{n / 1e3:.1f}K"
    return f"{int(n)}"


def has_intervals(table: Table) -> bool:
    """Whether any column holds bootstrap intervals (then the legend is printed)."""
    return any(c.kind == "interval" for c in table.columns)
