"""Render a :class:`~trajbench.report.table.Table` as Markdown, CSV, JSON or LaTeX, and
write it (:func:`write_table`).

Interval cells (:class:`~trajbench.eval.bootstrap.Interval`, columns of kind ``interval``)
print ``estimate [low, high]``; where the interval excludes zero the cell is marked with
a dagger (``†`` in Markdown, ``$^\\dagger$`` in LaTeX) and the table carries a legend line.

Every written table carries its :class:`~trajbench.eval.provenance.Provenance` (data source,
backbone, preset, seeds, commit, date, command) in a sidecar, ``<name>.provenance.json``
(:func:`provenance_sidecar`: the provenance and the table's notes), which every format
points to: Markdown in its last line, LaTeX in a short footnote (plus ``%`` comment
lines, which print nothing), JSON under ``"provenance"`` as well. The CSV is tidy: one
header row, one row per table row, no comment lines, numbers as numbers, so plain
``pandas.read_csv(path)`` reads it. All files are written atomically.

``columns`` (:func:`select_columns`): ``full`` (every column), ``paper`` (the label,
minADE_K, minFDE_K, MR_K (endpoint), minADE_1 and the Δ of minADE_K with its interval)
or a comma list of column keys; JSON always keeps every column.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Iterable, Sequence
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from trajbench.core.errors import ConfigError, DataError
from trajbench.core.io import atomic_write_bytes, atomic_write_json, read_json
from trajbench.eval.bootstrap import Interval, format_interval
from trajbench.eval.provenance import Provenance
from trajbench.report.table import Column, Row, Stat, Table, format_params, has_intervals

TABLE_FORMATS = ("md", "csv", "json", "tex")
COLUMN_CHOICES = ("paper", "full")
PROVENANCE_SUFFIX = ".provenance.json"
# a hyphen that is a minus sign: before a digit, not inside a word
_MINUS = re.compile(r"(?<![A-Za-z0-9])-(?=[0-9])")

DAGGER = "†"
INTERVAL_LEGEND = (
    "† the 95 % paired-bootstrap interval of the difference excludes zero "
    "(what each interval resamples, scenes or samples, is in the notes; "
    "see trajbench.eval.bootstrap)."
)


# ----------------------------------------------------------------------------- cells


def _plain(value: Any, column: Column) -> tuple[str, str | None]:
    """(main text, spread text or None) for a cell, no highlighting, no escaping."""
    if value is None:
        return "-", None
    if isinstance(value, Interval):  # differences carry a sign, a mean's interval none
        return format_interval(value, column.decimals, signed=column.kind == "interval"), None
    if column.kind == "check":
        return ("yes" if value else "-"), None
    if column.kind == "params":
        return format_params(value), None
    if column.kind == "int":
        return f"{int(value)}", None
    if column.kind == "text":
        return str(value), None
    if isinstance(value, Stat):
        spread = None if value.std is None else f"{value.std:.{column.decimals}f}"
        return f"{value.mean:.{column.decimals}f}", spread
    return f"{float(value):.{column.decimals}f}", None


_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    # the non-ASCII signs the tables print, in math mode (plain pdflatex has no glyphs)
    "±": r"$\pm$",
    "Δ": r"$\Delta$",
    "†": r"$^\dagger$",
    "≥": r"$\geq$",
}


def latex_escape(text: str) -> str:
    """Escape LaTeX's special characters in plain text."""
    return "".join(_LATEX_SPECIAL.get(ch, ch) for ch in text)


def _markdown_cell(value: Any, column: Column, mark: str | None) -> str:
    main, spread = _plain(value, column)
    if column.kind == "check":
        main = "✓" if value else "-"
    main = main.replace("|", r"\|")
    if isinstance(value, Interval) and column.kind == "interval" and value.excludes_zero:
        main = f"{main} {DAGGER}"
    if mark == "best":
        main = f"**{main}**"
    elif mark == "second":
        main = f"*{main}*"
    return f"{main} ± {spread}" if spread is not None else main


def _latex_cell(value: Any, column: Column, mark: str | None) -> str:
    main, spread = _plain(value, column)
    if column.kind == "check":
        return r"$\checkmark$" if value else "-"
    main = latex_escape(main)
    if column.kind in ("metric", "interval", "int"):
        main = _MINUS.sub("$-$", main)  # a minus sign, not a hyphen
    if isinstance(value, Interval) and column.kind == "interval" and value.excludes_zero:
        main = main + r"$^\dagger$"
    if mark == "best":
        main = rf"\textbf{{{main}}}"
    elif mark == "second":
        main = rf"\underline{{{main}}}"
    return f"{main} $\\pm$ {spread}" if spread is not None else main


def to_markdown(table: Table) -> str:
    """GitHub Markdown without HTML: title, the table (best **bold**, second *italic*),
    notes, and a line naming the provenance sidecar."""
    marks = table.highlights()
    lines = [f"## {table.title}", ""]
    headers = [c.header for c in table.columns]
    lines.append("| " + " | ".join(headers) + " |")
    aligns = [
        ":---" if c.kind == "text" else ":---:" if c.kind == "check" else "---:"
        for c in table.columns
    ]
    lines.append("| " + " | ".join(aligns) + " |")
    for i, row in enumerate(table.rows):
        cells = [
            _markdown_cell(row.cells.get(c.key), c, marks.get(c.key, {}).get(i))
            for c in table.columns
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        "Lower is better for every metric; best in **bold**, second in *italics*"
        " (ranked within each column; rows marked as not ranked are excluded)."
    )
    if has_intervals(table):
        lines.append(INTERVAL_LEGEND)
    if table.groups:
        lines.append(
            "Column groups: "
            + "; ".join(
                f"{heading}: {', '.join(c.header for c in table.columns if c.group == group)}"
                for group, heading in table.groups.items()
                if any(c.group == group for c in table.columns)
            )
            + "."
        )
    for note in table.notes:
        lines.append(f"- {note}")
    lines.append("")
    lines.append(
        f"Provenance (data source, backbone, preset, seeds, commit): {sidecar_name(table)}"
    )
    return "\n".join(lines) + "\n"


def to_csv(table: Table) -> str:
    """Tidy CSV: one header row and one row per table row, nothing else (the provenance
    is in the sidecar). Metric columns with a spread get a ``<key>_std`` and ``<key>_n``
    column; interval cells give ``<key>`` (the estimate), ``<key>_low``, ``<key>_high``;
    checks and ``ranked`` are ``true`` / ``false``; a text cell that starts with a
    number and a percent sign (a few-shot ratio, ``"10%"``) also gets ``<key>_value``,
    the number as a fraction (0.1)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    header: list[str] = []
    with_spread = {
        c.key
        for c in table.columns
        if any(isinstance(r.cells.get(c.key), Stat) for r in table.rows)
    }
    with_interval = {
        c.key
        for c in table.columns
        if any(isinstance(r.cells.get(c.key), Interval) for r in table.rows)
    }
    with_percent = {
        c.key
        for c in table.columns
        if c.kind == "text" and any(_percent(r.cells.get(c.key)) is not None for r in table.rows)
    }
    for c in table.columns:
        header.append(c.key)
        if c.key in with_spread:
            header.extend([f"{c.key}_std", f"{c.key}_n"])
        if c.key in with_interval:
            header.extend([f"{c.key}_low", f"{c.key}_high"])
        if c.key in with_percent:
            header.append(f"{c.key}_value")
    header.append("ranked")
    writer.writerow(header)
    for row in table.rows:
        out: list[str] = []
        for c in table.columns:
            value = row.cells.get(c.key)
            if c.key in with_interval:
                if isinstance(value, Interval):
                    out.extend([repr(value.estimate), repr(value.low), repr(value.high)])
                else:
                    out.extend(["", "", ""])
                continue
            if isinstance(value, Stat):
                out.extend(
                    [repr(value.mean), "" if value.std is None else repr(value.std), str(value.n)]
                )
                continue
            if value is None:
                out.append("")
            elif c.kind == "check":
                out.append("true" if value else "false")
            elif isinstance(value, float):
                out.append(repr(value))
            else:
                out.append(str(value))
            if c.key in with_spread:
                out.extend(["", "1" if value is not None else ""])
            if c.key in with_percent:
                fraction = _percent(value)
                out.append("" if fraction is None else repr(fraction))
        out.append("true" if row.rank else "false")
        writer.writerow(out)
    return buffer.getvalue()


def _percent(value: Any) -> float | None:
    """``"10%"`` / ``"100% (full data, reference)"`` -> 0.1 / 1.0; None for other cells."""
    match = re.match(r"\s*([0-9]+(?:\.[0-9]+)?)\s*%", value) if isinstance(value, str) else None
    return float(match.group(1)) / 100.0 if match else None


def _json_value(value: Any) -> Any:
    if isinstance(value, Interval):
        return value.to_dict()
    if isinstance(value, Stat):
        return {"mean": value.mean, "std": value.std, "n": value.n}
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


def to_json(table: Table) -> dict[str, Any]:
    """A self-describing dict: columns, rows, highlights, notes, provenance."""
    marks = table.highlights()
    return {
        "status": "measured",
        "name": table.name,
        "title": table.title,
        "lower_is_better": True,
        "columns": [
            {
                "key": c.key,
                "header": c.header,
                "latex": c.latex,
                "kind": c.kind,
                "group": c.group,
                "decimals": c.decimals,
                "rank": c.rank,
                "ranked": c.ranked,
            }
            for c in table.columns
        ],  # fmt: skip
        "groups": dict(table.groups),
        "rows": [
            {**{c.key: _json_value(r.cells.get(c.key)) for c in table.columns}, "ranked": r.rank}
            for r in table.rows
        ],
        "highlights": {key: {str(i): m for i, m in v.items()} for key, v in marks.items()},
        "notes": list(table.notes),
        "label": table.label,
        "provenance": table.provenance.to_dict(),
    }


def _cell_from_json(value: Any) -> Any:
    """The inverse of :func:`_json_value`: an interval or a seed statistic back from its dict."""
    if isinstance(value, dict) and {"estimate", "low", "high"} <= set(value):
        known = {f.name for f in fields(Interval)}
        return Interval(**{k: v for k, v in value.items() if k in known})
    if isinstance(value, dict) and {"mean", "std", "n"} <= set(value):
        return Stat(mean=value["mean"], std=value["std"], n=int(value["n"]))
    return value


def from_json(data: dict[str, Any], where: str = "table JSON") -> Table:
    """The :class:`Table` that :func:`to_json` wrote, so that Markdown, CSV and LaTeX can
    be regenerated from the JSON alone (``trajbench tables``). A file without the column
    details :func:`to_json` writes (``decimals``, ``rank``) is refused naming ``where``."""
    try:
        columns = [
            Column(
                key=c["key"], header=c["header"], latex=c.get("latex"), kind=c["kind"],
                group=c["group"], decimals=int(c["decimals"]), rank=bool(c["rank"]),
            )
            for c in data["columns"]
        ]  # fmt: skip
        rows = [
            Row(
                cells={c.key: _cell_from_json(r.get(c.key)) for c in columns},
                rank=bool(r.get("ranked", True)),
            )
            for r in data["rows"]
        ]
        provenance = Provenance(**data["provenance"])
        return Table(
            name=str(data["name"]), title=str(data["title"]), columns=columns, rows=rows,
            provenance=provenance, notes=list(data.get("notes", [])),
            label=str(data.get("label", "")), groups=dict(data.get("groups", {})),
        )  # fmt: skip
    except (KeyError, TypeError, ValueError) as error:
        raise DataError(
            f"{where}: not a table written by trajbench ({type(error).__name__}: {error}); "
            "tables written before the column details were stored cannot be re-rendered"
        ) from None


def render_from_json(path: Path | str, columns: str = "full") -> dict[str, Path]:
    """Rewrite ``<stem>.{md,csv,tex}`` and the provenance sidecar beside the table JSON
    at ``path`` (the JSON itself is left as it is)."""
    path = Path(path)
    table = from_json(read_json(path), str(path))
    return write_table(table, path.parent, formats=("md", "csv", "tex"), columns=columns)


def to_latex(table: Table) -> str:
    """A booktabs ``table*`` (both columns of a two-column paper), the tabular inside
    ``\\resizebox{\\textwidth}{!}`` so that a wide table fits the page.

    Needs ``\\usepackage{booktabs}``, ``graphicx`` (``\\resizebox``) and ``amssymb`` (for
    ``\\checkmark``). No vertical rules; measured and published columns sit under their
    own ``\\multicolumn`` heading with a ``\\cmidrule``. Best values are ``\\textbf``,
    second ``\\underline``; negative numbers carry a real minus sign (``$-$``). A short
    footnote: the dagger's legend and the provenance sidecar's name.
    """
    marks = table.highlights()
    lines = [f"% {line}" for line in table.provenance.lines()]
    lines.append(
        "% Requires \\usepackage{booktabs}, \\usepackage{graphicx} and \\usepackage{amssymb}."
    )
    spec = "".join(
        "l" if c.kind == "text" and index == 0 else "c" for index, c in enumerate(table.columns)
    )
    lines += [
        r"\begin{table*}[htpb]",
        r"\centering",
        rf"\caption{{{latex_escape(table.title)}}}",
    ]
    if table.label:
        lines.append(rf"\label{{{table.label}}}")
    lines += [
        r"\resizebox{\textwidth}{!}{%",
        rf"\begin{{tabular}}{{@{{}}{spec}@{{}}}}",
        r"\toprule",
    ]
    runs = _group_runs(table.columns)
    if len({g for g, _, _ in runs}) > 1:
        heads, rules = [], []
        for group, start, length in runs:
            heading = table.groups.get(group, "")
            heads.append(
                rf"\multicolumn{{{length}}}{{c}}{{{latex_escape(heading)}}}"
                if heading
                else " & ".join([""] * length)
            )
            if heading:
                rules.append(rf"\cmidrule(lr){{{start + 1}-{start + length}}}")
        lines.append(" & ".join(heads) + r" \\ " + " ".join(rules))
    lines.append(
        " & ".join(c.latex or latex_escape(c.header) for c in table.columns) + r" \\ \midrule"
    )
    for i, row in enumerate(table.rows):
        cells = [
            _latex_cell(row.cells.get(c.key), c, marks.get(c.key, {}).get(i)) for c in table.columns
        ]
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}}"]
    footer = []
    if has_intervals(table):
        footer.append(r"$^\dagger$ " + latex_escape(INTERVAL_LEGEND.removeprefix(DAGGER).strip()))
    commit = table.provenance.to_dict().get("commit") or "unknown"
    footer.append(
        latex_escape(
            f"Measured with trajbench (commit {str(commit)[:12]}); data, backbone, preset, "
            f"seeds and notes in {sidecar_name(table)}."
        )
    )
    lines.append(r"\par\smallskip{\footnotesize " + r" \\ ".join(footer) + "}")
    lines.append(r"\end{table*}")
    return "\n".join(lines) + "\n"


def _group_runs(columns: Sequence[Column]) -> list[tuple[str, int, int]]:
    """Consecutive runs of columns with the same group: (group, first index, length)."""
    runs: list[tuple[str, int, int]] = []
    for index, c in enumerate(columns):
        if runs and runs[-1][0] == c.group:
            group, start, length = runs[-1]
            runs[-1] = (group, start, length + 1)
        else:
            runs.append((c.group, index, 1))
    return runs


def sidecar_name(table: Table) -> str:
    """The file name of the table's provenance sidecar, ``<name>.provenance.json``."""
    return f"{table.name}{PROVENANCE_SUFFIX}"


def provenance_sidecar(table: Table) -> dict[str, Any]:
    """What the sidecar holds: the table's name and title, its provenance (data source,
    backbone, preset, seeds, commit, date, command) and its notes."""
    return {
        "table": table.name,
        "title": table.title,
        "provenance": table.provenance.to_dict(),
        "provenance_lines": table.provenance.lines(),
        "notes": list(table.notes),
    }


def select_columns(table: Table, columns: str = "full") -> Table:
    """The table with the chosen columns (rows and provenance unchanged).

    ``full``: all. ``paper``: the leading text column (the row label), then minADE_K,
    minFDE_K, MR_endpoint_K, minADE_1 and ``delta_minADE_K`` (the Δ with its interval;
    ``ci_minADE_K`` where the table has no Δ), K the largest k of the table's metrics,
    in that order, those the table has. Otherwise a comma list of column keys, in the
    order given (unknown keys: a ConfigError listing the table's)."""
    if columns == "full":
        return table
    keys = [c.key for c in table.columns]
    if columns == "paper":
        ks = [int(m.group(1)) for k in keys if (m := re.fullmatch(r"minADE_(\d+)", k))]
        big = max(ks, default=1)
        wanted = [keys[0], f"minADE_{big}", f"minFDE_{big}", f"MR_endpoint_{big}", "minADE_1"]
        wanted.append(
            f"delta_minADE_{big}" if f"delta_minADE_{big}" in keys else f"ci_minADE_{big}"
        )
        chosen = [k for k in dict.fromkeys(wanted) if k in keys]
    else:
        chosen = [k.strip() for k in columns.split(",") if k.strip()]
        unknown = [k for k in chosen if k not in keys]
        if unknown or not chosen:
            raise ConfigError(
                f"--columns {columns!r}: {table.name} has no column {unknown or columns!r}; "
                f"use paper, full or a comma list of {', '.join(keys)}"
            )
    by_key = {c.key: c for c in table.columns}
    return replace(table, columns=[by_key[k] for k in chosen])


def write_table(
    table: Table,
    out_dir: Path | str,
    formats: Iterable[str] = TABLE_FORMATS,
    columns: str = "full",
) -> dict[str, Path]:
    """Write ``<out_dir>/<table.name>.{md,csv,json,tex}`` and the provenance sidecar
    ``<table.name>.provenance.json`` atomically; return the paths (the sidecar under
    ``"provenance"``). ``columns`` (:func:`select_columns`) applies to md, csv and tex."""
    out = Path(out_dir)
    paths: dict[str, Path] = {}
    shown = select_columns(table, columns)
    for fmt in formats:
        path = out / f"{table.name}.{fmt}"
        if fmt == "md":
            atomic_write_bytes(path, to_markdown(shown).encode())
        elif fmt == "csv":
            atomic_write_bytes(path, to_csv(shown).encode())
        elif fmt == "json":
            atomic_write_json(path, to_json(table))
        elif fmt == "tex":
            atomic_write_bytes(path, to_latex(shown).encode())
        else:
            raise ConfigError(
                f"unknown table format {fmt!r}; choose from {', '.join(TABLE_FORMATS)}"
            )
        paths[fmt] = path
    sidecar = out / sidecar_name(table)
    atomic_write_json(sidecar, provenance_sidecar(table))
    paths["provenance"] = sidecar
    return paths
