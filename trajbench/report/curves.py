"""Training curves from runs' ``metrics.csv``: the training loss and the selection metric
against the optimizer step, one line per run (``trajbench curves``)."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

from trajbench.core.errors import DataError
from trajbench.report.figures import _matplotlib, save_figure


def read_curve(run_dir: Path) -> dict[str, list[float]]:
    """``metrics.csv`` as columns of floats (an empty cell is NaN); a DataError naming the
    file when it is missing or has no ``step`` column."""
    path = Path(run_dir) / "metrics.csv"
    if not path.is_file():
        raise DataError(f"{path}: not found; is {run_dir} a run folder (trajbench train)?")
    with path.open(newline="") as stream:
        rows = list(csv.DictReader(stream))
    if not rows or "step" not in rows[0]:
        raise DataError(f"{path}: no evaluations (no rows with a 'step' column)")
    return {
        key: [float(row[key]) if row.get(key) not in (None, "") else math.nan for row in rows]
        for key in rows[0]
    }


def selection_column(columns: Sequence[str]) -> str | None:
    """The selection metric's column: ``select_minADE_<K>`` (the largest K), else None."""
    chosen = sorted(
        (c for c in columns if c.startswith("select_minADE_")),
        key=lambda c: int(c.rsplit("_", 1)[1]),
    )
    return chosen[-1] if chosen else None


def curves_figure(runs: Sequence[Path], stem: Path) -> list[Path]:
    """Two panels, ``train_total`` (the training loss, mean per evaluation interval) and the
    selection split's minADE_K against the step, one line per run labelled with its
    folder name; the legend below the panels. PNG and PDF."""
    plt = _matplotlib()
    curves = {Path(run).name: read_curve(Path(run)) for run in runs}
    figure, axes = plt.subplots(1, 2, figsize=(7.2, 2.9))
    for name, curve in curves.items():
        axes[0].plot(curve["step"], curve.get("train_total", []), marker=".", label=name)
        column = selection_column(list(curve))
        if column is not None:
            axes[1].plot(curve["step"], curve[column], marker=".", label=name)
    axes[0].set_ylabel("training loss", fontsize=8)
    axes[1].set_ylabel("selection minADE_K (m)", fontsize=8)
    if not any(selection_column(list(c)) for c in curves.values()):
        axes[1].text(0.5, 0.5, "no selection split", ha="center", transform=axes[1].transAxes)
    for axis in axes:
        axis.set_xlabel("step", fontsize=8)
        axis.tick_params(labelsize=7)
        axis.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    figure.legend(handles, labels, loc="lower center", ncol=min(len(labels), 3), fontsize=7,
                  frameon=False)  # fmt: skip
    figure.tight_layout(rect=(0.0, 0.08 + 0.05 * ((len(labels) - 1) // 3), 1.0, 1.0))
    return save_figure(figure, stem, ("png", "pdf"))
