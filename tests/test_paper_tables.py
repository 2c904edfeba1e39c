"""Tables for a paper: what their cells say and that the files parse back."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pandas as pd
import pytest
from shard_fixtures import write_shard_folder

from trajbench.harness import sweep
from trajbench.harness.options import too_short_to_tell
from trajbench.report import tables


def test_a_run_with_too_few_evaluations_reads_too_short_to_tell() -> None:
    # S = 40: the rule compares the best up to step 32 with the best overall
    assert too_short_to_tell([20, 40], 40)  # one evaluation on each side
    assert too_short_to_tell([8, 16, 24, 32, 40], 40)  # four before 32, one after
    assert not too_short_to_tell([8, 16, 24, 32, 36, 40], 40)
    assert not too_short_to_tell(list(range(2, 41, 2)), 40)  # eval_every = S / 20
    short = SimpleNamespace(converged=tables.TOO_SHORT)
    yes = SimpleNamespace(converged=True)
    assert tables.converged_text([short, short]) == "too short to tell"
    assert tables.converged_text([yes, short, yes]) == "too short to tell (1 of 3 seeds)"
    assert tables.converged_text([yes]) == "yes"


# ------------------------------------------------------------- an ablation for a paper


@pytest.fixture(scope="module")
def paper_tables(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Path]]:
    """The ablation of the sweep tests (stand-in runner, two seeds, one baseline) with
    ``columns="paper"``."""
    from test_sweep import FakeBaseline, FakeRunner, _settings

    from trajbench import baselines

    tmp_path = tmp_path_factory.mktemp("paper")
    registry = {"cv": FakeBaseline("constant velocity", False, 3.0)}
    with pytest.MonkeyPatch.context() as monkeypatch:
        monkeypatch.setattr(baselines, "get_baseline", registry.__getitem__)
        monkeypatch.setattr(baselines, "BASELINES", registry)
        yield _ablation(tmp_path, FakeRunner(), _settings)


def _ablation(tmp_path: Path, runner: Any, make_settings: Any) -> dict[str, Path]:
    shards = write_shard_folder(tmp_path / "shards", {"mini_train": 20, "mini_val": 8})
    settings = make_settings(shards, tmp_path / "out", seeds=(0, 1), columns="paper")
    config = sweep.AblationConfig(settings, baselines=("cv",), learned_baselines=(), bootstrap=200)
    paths: dict[str, Path] = sweep.run_ablation(config, runner=runner).tables["ablation_k5"]
    return paths


def test_a_paper_table_reads_back_with_plain_pandas(paper_tables: dict[str, Path]) -> None:
    frame = pd.read_csv(paper_tables["csv"])  # no comment= needed: nothing but the table
    assert list(frame.columns) == [
        "model", "minADE_5", "minADE_5_std", "minADE_5_n", "minFDE_5", "minFDE_5_std",
        "minFDE_5_n", "MR_endpoint_5", "MR_endpoint_5_std", "MR_endpoint_5_n", "minADE_1",
        "minADE_1_std", "minADE_1_n", "delta_minADE_5", "delta_minADE_5_low",
        "delta_minADE_5_high", "ranked",
    ]  # fmt: skip
    numeric = [c for c in frame.columns if c not in ("model", "ranked")]
    assert all(pd.api.types.is_numeric_dtype(frame[c]) for c in numeric)
    assert frame["ranked"].dtype == bool
    full = frame.set_index("model").loc["Traj-LLM"]
    # the stand-in's seeds 0 and 1 score 1.00 and 1.01 (tests/test_sweep.py FakeRunner)
    assert full["minADE_5"] == pytest.approx(1.005) and full["minADE_5_n"] == 2
    lstm_free = frame.set_index("model").loc["w/o LLM"]
    assert lstm_free["delta_minADE_5"] == pytest.approx(0.3 * 1.005)  # 1.3x the full model
    assert lstm_free["delta_minADE_5_low"] <= lstm_free["delta_minADE_5"]
    # JSON keeps every column; the sidecar holds the provenance
    data = json.loads(paper_tables["json"].read_text())
    assert any(c["key"] == "converged" for c in data["columns"])
    sidecar = json.loads(paper_tables["provenance"].read_text())
    assert sidecar["provenance"]["data_source"] == "fixture" and sidecar["notes"]


def test_paper_markdown_and_latex(paper_tables: dict[str, Path], tmp_path: Path) -> None:
    md = paper_tables["md"].read_text()
    assert "<" not in md and "ablation_k5.provenance.json" in md
    header = next(line for line in md.splitlines() if line.startswith("| Model"))
    assert header.count("|") == 7  # label + 5 paper columns
    tex = paper_tables["tex"].read_text()
    assert r"\begin{table*}" in tex and r"\resizebox{\textwidth}{!}{%" in tex
    assert r"\toprule" in tex and r"\cmidrule" not in tex.split(r"\midrule")[1]
    body = tex.split(r"\midrule")[1].split(r"\bottomrule")[0]
    assert re.search(r"(?<![$A-Za-z])-[0-9]", body) is None  # every minus is $-$
    if shutil.which("pdflatex") is None:
        pytest.skip("pdflatex not installed: the LaTeX is checked as text only")
    document = tmp_path / "paper.tex"
    document.write_text(
        "\\documentclass[twocolumn]{article}\n\\usepackage{booktabs,graphicx,amssymb}\n"
        "\\begin{document}\n\\input{" + str(paper_tables["tex"]) + "}\n\\end{document}\n"
    )
    result = subprocess.run(
        ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", document.name],
        cwd=tmp_path, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-2000:]
    assert (tmp_path / "paper.pdf").is_file()


# ------------------------------------------------------------------ figures for a paper


def test_a_paper_figure_keeps_its_provenance_out_of_the_image(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from PIL import Image

    from trajbench import report
    from trajbench.eval.provenance import Provenance
    from trajbench.report.table import Stat

    provenance = Provenance(
        data_source="synthetic", backbone="minilm-l6 (pretrained)", preset="tiny",
        seeds=[0, 1], commit="abc123", date="2025-01-01T00:00:00Z", command="trajbench fewshot",
    )  # fmt: skip
    points = [
        report.CurvePoint(
            r, {m: Stat.of([v, v + 0.1]) for m in ("minADE", "minFDE", "MR_endpoint")}
        )
        for r, v in ((0.1, 2.0), (0.5, 1.5))
    ]
    drawn: list[Any] = []
    real_save = report.figures.save_figure

    def keep(figure: Any, stem: Path, *args: Any, **kwargs: Any) -> list[Path]:
        drawn.append(figure)
        return real_save(figure, stem, *args, **kwargs)

    monkeypatch.setattr(report.figures, "save_figure", keep)
    paths = report.fewshot_figure(5, points, None, None, None, provenance, tmp_path / "curve")
    assert [p.name for p in paths] == [
        "curve.png", "curve.svg", "curve.pdf", "curve.provenance.json"
    ]  # fmt: skip
    (figure,) = drawn
    texts = [t.get_text() for t in figure.texts] + [a.get_title() for a in figure.axes]
    assert not any("abc123" in t or "synthetic" in t for t in texts)  # nothing in the image
    assert figure._suptitle is None
    assert all(a.get_legend() is None for a in figure.axes) and figure.legends  # outside
    # the panels fill the width: the three axes span at least 90 % of it
    left = min(a.get_position().x0 for a in figure.axes)
    right = max(a.get_position().x1 for a in figure.axes)
    assert right - left >= 0.9
    description = Image.open(tmp_path / "curve.png").text["Description"]
    assert "commit: abc123" in description and "data source: synthetic" in description
    sidecar = json.loads((tmp_path / "curve.provenance.json").read_text())
    assert sidecar["provenance_lines"] == provenance.lines()
    assert (tmp_path / "curve.pdf").read_bytes().startswith(b"%PDF")
