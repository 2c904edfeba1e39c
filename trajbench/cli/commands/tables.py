"""`trajbench tables`: Markdown, CSV and LaTeX regenerated from a table's JSON."""

from __future__ import annotations

from pathlib import Path

import typer

from trajbench.core.errors import ConfigError


def register(app: typer.Typer) -> None:
    """Add ``tables`` to the app."""

    @app.command("tables")
    def tables_command(
        paths: list[Path] = typer.Argument(
            ...,
            metavar="PATH",
            help="Table JSON files (ablate / fewshot output), or folders searched for *.json tables.",
        ),
        columns: str = typer.Option(
            "full", "--columns", help="paper | full | a comma-separated list of column keys."
        ),
    ) -> None:
        """Rewrite each table's .md, .csv, .tex and provenance sidecar beside its .json.

        Committed results keep only the JSON (and the Markdown): this turns them back into
        every format, e.g. `trajbench tables leaderboards/results --columns paper`.
        """
        from trajbench.report.render import render_from_json

        found: list[Path] = []
        for path in paths:
            if path.is_dir():
                found += sorted(
                    p for p in path.rglob("*.json") if not p.name.endswith(".provenance.json")
                    and p.parent.name == "tables"
                )  # fmt: skip
            elif path.is_file():
                found.append(path)
            else:
                raise ConfigError(f"{path}: no such file or folder")
        if not found:
            raise ConfigError(f"no table JSON under {', '.join(map(str, paths))} (tables/*.json)")
        for path in found:
            written = render_from_json(path, columns=columns)
            typer.echo(f"{path}: " + ", ".join(sorted(p.name for p in written.values())))
