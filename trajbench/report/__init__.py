"""Result tables (Markdown, CSV, JSON, LaTeX) and figures (curves, qualitative plots).

A package of single-purpose modules, every public name re-exported here
(``from trajbench import report; report.write_table(...)``):

- :mod:`trajbench.report.table`: the table model (:class:`Stat`, :class:`Column`,
  :class:`Row`, :class:`Table` and its highlighting);
- :mod:`trajbench.report.render`: the Markdown, CSV, JSON and LaTeX renderers and
  :func:`write_table`;
- :mod:`trajbench.report.published`: the paper's published numbers
  (:func:`load_published` and the ``published_*`` helpers);
- :mod:`trajbench.report.figures`: few-shot curves, one-sample figures, :func:`save_figure`;
- :mod:`trajbench.report.scenes`: :func:`run_record` and the qualitative scenes of a run.

A :class:`Table` is a list of :class:`Column` specs and :class:`Row` values. Metric
cells are :class:`Stat` (mean, sample standard deviation over seeds, count), plain
floats (published numbers), or ``None`` (not available, printed ``-``).

Highlighting follows the paper: in every ranked column the best value is bold and the
second best underlined; **lower is better for every metric** (minADE, minFDE, MR,
Brier-minFDE, parameters are never ranked). Values are compared at the precision they
are printed with, so two cells that read the same are highlighted the same. Rows with
``rank=False`` (an oracle, a published reference) are printed but never highlighted
and never take a rank from a fair competitor.

Interval cells (:class:`~trajbench.eval.bootstrap.Interval`, columns of kind ``interval``)
print ``estimate [low, high]``; where the interval excludes zero the cell is marked with
a dagger (``†`` in Markdown, ``$^\\dagger$`` in LaTeX) and the table carries a legend line.
They are never ranked.

Every written table carries its :class:`~trajbench.eval.provenance.Provenance` (data source,
backbone, preset, seeds, commit, date, command): Markdown as a list under the table,
CSV as leading ``# key: value`` comment lines (read with
``pandas.read_csv(path, comment="#")``), JSON under ``"provenance"``, LaTeX as comment
lines plus a footnote inside the table. All files are written atomically.
"""

from __future__ import annotations

from trajbench.report.figures import (
    CURVE_METRICS,
    CurvePoint,
    SampleScene,
    fewshot_figure,
    safe_file_name,
    sample_figure,
    save_figure,
)
from trajbench.report.published import (
    LEADERBOARDS,
    PUBLISHED,
    load_published,
    published_ablation,
    published_fewshot,
    published_full_result,
    published_parameters,
)
from trajbench.report.render import (
    DAGGER,
    INTERVAL_LEGEND,
    TABLE_FORMATS,
    latex_escape,
    to_csv,
    to_json,
    to_latex,
    to_markdown,
    write_table,
)
from trajbench.report.scenes import (
    checkpoint_suffix,
    predictions_path,
    qualitative_scenes,
    run_record,
)
from trajbench.report.table import (
    CellKind,
    Column,
    Row,
    Stat,
    Table,
    format_params,
    has_intervals,
)

__all__ = [
    "CURVE_METRICS",
    "CellKind",
    "Column",
    "CurvePoint",
    "DAGGER",
    "INTERVAL_LEGEND",
    "LEADERBOARDS",
    "PUBLISHED",
    "Row",
    "SampleScene",
    "Stat",
    "TABLE_FORMATS",
    "Table",
    "fewshot_figure",
    "format_params",
    "has_intervals",
    "latex_escape",
    "load_published",
    "published_ablation",
    "published_fewshot",
    "published_full_result",
    "published_parameters",
    "checkpoint_suffix",
    "predictions_path",
    "qualitative_scenes",
    "run_record",
    "safe_file_name",
    "sample_figure",
    "save_figure",
    "to_csv",
    "to_json",
    "to_latex",
    "to_markdown",
    "write_table",
]
