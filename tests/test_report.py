"""Table rendering (highlighting, provenance, every format), published data, provenance."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from trajbench import report
from trajbench.core.errors import DataError
from trajbench.eval import provenance
from trajbench.eval.provenance import Provenance
from trajbench.report import Column, Row, Stat, Table
from trajbench.schema import SCHEMA_VERSION, atomic_write_json

PROV = Provenance(
    data_source="synthetic",
    backbone="minilm-l6 (pretrained)",
    preset="tiny",
    seeds=[0, 1],
    commit="abc123",
    date="2025-01-01T00:00:00Z",
    command="trajbench ablate --k 5",
    extra={"val split": "val (8 samples)"},
)


def _table() -> Table:
    columns = [
        Column("model", "Model", kind="text", group=""),
        Column("llm", "LLM", kind="check", group=""),
        Column("params", "Params", kind="params", group=""),
        Column("minADE", "minADE_5", r"minADE$_5$"),
        Column("MR", "MR_5"),
        Column("paper_minADE", "minADE", group="published", decimals=2),
    ]
    rows = [
        Row(
            {
                "model": "Traj-LLM",
                "llm": True,
                "params": 7_720_000,
                "minADE": Stat.of([1.0, 1.2]),
                "MR": 0.30,
                "paper_minADE": 1.24,
            }
        ),
        Row(
            {
                "model": "w/o LLM",
                "llm": False,
                "params": 1_690_000,
                "minADE": Stat.of([1.3]),
                "MR": 0.20,
                "paper_minADE": 1.30,
            }
        ),
        Row(
            {
                "model": "w/o Lane",
                "llm": True,
                "params": 5_010_000,
                "minADE": Stat.of([1.5]),
                "MR": 0.2000004,
                "paper_minADE": 1.32,
            }
        ),
        Row(
            {
                "model": "oracle_x & co",
                "llm": False,
                "params": 0,
                "minADE": 0.01,
                "MR": 0.0,
                "paper_minADE": None,
            },
            rank=False,
        ),
    ]
    return Table(
        "t",
        "Ablation, K=5",
        columns,
        rows,
        PROV,
        notes=["50% of data"],
        label="tab:t",
        groups={"published": "paper"},
    )


def test_stat_mean_and_sample_std() -> None:
    s = Stat.of([1.0, 2.0, 3.0])
    assert s.mean == 2.0 and s.std == pytest.approx(1.0) and s.n == 3
    assert Stat.of([4.0]).std is None


def test_highlights_lower_is_better_ties_and_unranked_rows() -> None:
    marks = _table().highlights()
    assert marks["minADE"] == {0: "best", 1: "second"}  # the oracle (row 3) takes no rank
    # 0.2 and 0.2000004 print the same at 3 decimals: both best, then 0.3 second
    assert marks["MR"] == {1: "best", 2: "best", 0: "second"}
    assert marks["paper_minADE"] == {0: "best", 1: "second"}
    assert "params" not in marks and "llm" not in marks


def test_latex_booktabs_bold_underline_and_provenance() -> None:
    tex = report.to_latex(_table())
    assert r"\toprule" in tex and r"\midrule" in tex and r"\bottomrule" in tex
    assert r"\begin{tabular}{@{}lccccc@{}}" in tex and "|" not in tex.split("tabular")[1]
    assert r"\begin{table*}" in tex and r"\resizebox{\textwidth}{!}{%" in tex
    lines = {line.split(" & ")[0]: line for line in tex.splitlines() if " & " in line}
    assert r"\textbf{1.100} $\pm$ 0.141" in lines["Traj-LLM"]
    assert r"\underline{0.300}" in lines["Traj-LLM"] and r"\textbf{1.24}" in lines["Traj-LLM"]
    assert r"\underline{1.300}" in lines["w/o LLM"] and r"\textbf{0.200}" in lines["w/o LLM"]
    assert r"$\checkmark$" in lines["Traj-LLM"] and "7.72M" in lines["Traj-LLM"]
    oracle = lines[r"oracle\_x \& co"]  # escaped, and never highlighted
    assert r"\textbf" not in oracle and r"\underline" not in oracle
    assert r"\multicolumn{1}{c}{paper}" in tex and r"\cmidrule(lr){6-6}" in tex
    assert r"\label{tab:t}" in tex
    for line in PROV.lines():
        assert f"% {line}" in tex
    footnote = tex.split(r"\bottomrule")[1]  # short: it points to the sidecar
    assert "t.provenance.json" in footnote and "data source" not in footnote


def test_markdown_highlight_and_provenance() -> None:
    md = report.to_markdown(_table())
    row = next(line for line in md.splitlines() if line.startswith("| Traj-LLM"))
    assert "**1.100** ± 0.141" in row and "*0.300*" in row and "✓" in row
    assert "<" not in md  # no HTML
    assert "Column groups: paper: minADE." in md and "- 50% of data" in md
    assert md.rstrip().endswith("t.provenance.json")


def test_csv_reads_back_with_pandas_and_carries_provenance(tmp_path: Path) -> None:
    paths = report.write_table(_table(), tmp_path)
    assert sorted(paths) == ["csv", "json", "md", "provenance", "tex"]
    sidecar = json.loads(paths["provenance"].read_text())
    assert sidecar["provenance_lines"] == PROV.lines() and sidecar["notes"] == ["50% of data"]
    assert not paths["csv"].read_text().startswith("#")
    frame = pd.read_csv(paths["csv"])
    assert list(frame["model"]) == ["Traj-LLM", "w/o LLM", "w/o Lane", "oracle_x & co"]
    assert frame.loc[0, "minADE"] == pytest.approx(1.1)
    assert frame.loc[0, "minADE_std"] == pytest.approx(np.std([1.0, 1.2], ddof=1))
    assert np.isnan(frame.loc[1, "minADE_std"]) and frame.loc[1, "minADE_n"] == 1
    assert list(frame["ranked"]) == [True, True, True, False]
    data = json.loads(paths["json"].read_text())
    assert data["status"] == "measured" and data["provenance"]["commit"] == "abc123"
    assert data["rows"][0]["minADE"] == {
        "mean": pytest.approx(1.1),
        "std": pytest.approx(0.1414, abs=1e-4),
        "n": 2,
    }
    assert data["highlights"]["MR"] == {"1": "best", "2": "best", "0": "second"}
    assert not list(tmp_path.glob(".*tmp"))  # atomic writes leave no temporaries


@pytest.mark.parametrize(
    "name",
    [
        "table1_comparison_k5",
        "table2_comparison_k10",
        "table3_compute",
        "table5_ablation_k5",
        "table6_ablation_k10",
        "table7_fewshot_k5",
        "table8_fewshot_k10",
    ],
)
def test_published_tables_are_labelled_published(name: str) -> None:
    data = report.load_published(name)
    assert data["status"] == "published" and data["rows"] and "source" in data


def test_published_numbers_match_the_reference() -> None:
    assert report.published_ablation(5)["no_lane"] == {
        "model": "w/o Lane",
        "variant": "no_lane",
        "llm": True,
        "lane": False,
        "minADE": 1.32,
        "minFDE": 2.64,
        "MR": 0.49,
    }
    assert report.published_ablation(10)["full"]["MR"] == 0.23
    assert report.published_fewshot(5)[0.1] == {
        "ratio": 0.1,
        "minADE": 3.26,
        "minFDE": 10.07,
        "MR": 0.72,
    }
    assert report.published_fewshot(10)[0.4]["minFDE"] == 1.99
    assert report.published_full_result(10) == {
        "model": "Traj-LLM",
        "minADE": 0.99,
        "minFDE": 1.73,
        "MR": 0.23,
    }
    assert report.published_parameters() == {
        "no_lane": 5_010_000,
        "no_llm": 1_690_000,
        "full": 7_720_000,
    }
    k5 = {r["model"]: r for r in report.load_published("table1_comparison_k5")["rows"]}
    assert k5["LAformer"] == {"model": "LAformer", "minADE": 1.19, "minFDE": None, "MR": 0.48}
    assert k5["PGP"]["MR"] == 0.52
    assert report.published_ablation(1) == {} and report.published_fewshot(6) == {}


def test_format_params() -> None:
    assert [report.format_params(n) for n in (7_720_000, 12_345, 512, None)] == [
        "7.72M",
        "12.3K",
        "512",
        "-",
    ]


def _manifest(root: Path, source: str, splits: dict[str, int], **extra: object) -> Path:
    atomic_write_json(
        root / "manifest.json",
        {
            "schema_version": SCHEMA_VERSION,
            "source": source,
            "splits": {s: {"samples": n} for s, n in splits.items()},
            **extra,
        },
    )
    return root


@pytest.mark.parametrize(
    "source, splits, extra, label",
    [
        ("synthetic", {"train": 10, "val": 5}, {}, provenance.DATA_SOURCE_SYNTHETIC),
        ("scenarionet", {"mini_train": 10}, {}, provenance.DATA_SOURCE_SCENARIONET_MINI),
        ("nuscenes", {"mini_train": 10, "mini_val": 4}, {}, provenance.DATA_SOURCE_NUSCENES_MINI),
        (
            "nuscenes",
            {"train": 10, "val": 4},
            {"version": "v1.0-mini"},
            provenance.DATA_SOURCE_NUSCENES_MINI,
        ),
        (
            "nuscenes",
            {"train": 10, "train_val": 3, "val": 4},
            {"version": "v1.0-trainval"},
            provenance.DATA_SOURCE_NUSCENES_FULL,
        ),
    ],
)
def test_data_source_labels(
    tmp_path: Path, source: str, splits: dict[str, int], extra: dict[str, object], label: str
) -> None:
    found = provenance.data_source(_manifest(tmp_path, source, splits, **extra))
    assert found.label == label and found.kind == source
    assert found.splits == splits


def test_data_source_without_manifest_is_a_data_error(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="manifest"):
        provenance.data_source(tmp_path)


def test_git_commit_outside_a_checkout(tmp_path: Path) -> None:
    assert provenance.git_commit(tmp_path) == "unknown (no git checkout)"
    here = provenance.git_commit()
    assert here != "unknown (no git checkout)" and len(here.split("-")[0]) == 12


def test_sample_figure_writes_a_png(tmp_path: Path) -> None:
    scene = report.SampleScene(
        sample_id="a/b",
        lanes=[np.array([[0.0, -5.0], [0.0, 40.0]])],
        history=np.array([[0.0, -4.0], [0.0, -2.0], [0.0, 0.0]]),
        future=np.stack([np.zeros(12), np.arange(1, 13) * 2.0], axis=1),
        predictions=np.stack(
            [np.stack([np.zeros(12) + dx, np.arange(1, 13) * 2.0], axis=1) for dx in (0, 1, 2)]
        ),
        probabilities=np.array([0.6, 0.3, 0.1]),
        neighbors=[np.array([[3.5, 0.0], [3.5, 2.0]])],
    )
    paths = report.sample_figure(scene, tmp_path / report.safe_file_name(scene.sample_id))
    assert [p.name for p in paths] == ["a_b.png"] and paths[0].read_bytes()[:4] == b"\x89PNG"


def _fake_run(tmp_path: Path, k: int = 3) -> Path:
    """A run directory with what ``trajbench plot`` reads: config.json and predictions
    in the trainer's format (modes ranked, agent and global frames)."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from shard_fixtures import write_shard_folder

    from trajbench.data import ShardDataset
    from trajbench.schema import to_global

    shards = write_shard_folder(
        tmp_path / "shards", {"mini_train": 4, "mini_val": 5}, with_maps=False
    )
    run = tmp_path / "run"
    atomic_write_json(
        run / "config.json",
        {
            "run": {
                "shards": str(shards),
                "model": "trajllm",
                "variant": "full",
                "training": {"report_split": "mini_val"},
            },
            "data": {"report_split": "mini_val"},
        },
    )
    rows: dict[str, list[object]] = {
        "sample_id": [],
        "mode": [],
        "probability": [],
        "trajectory": [],
        "trajectory_global": [],
    }
    for s in ShardDataset(shards, "mini_val").samples:
        for mode in range(k):
            local = s["target_future"] + np.array([mode * 0.5, 0.0], np.float32)
            rows["sample_id"].append(s["sample_id"])
            rows["mode"].append(mode)
            rows["probability"].append([0.5, 0.3, 0.2][mode])
            rows["trajectory"].append(local.reshape(-1).tolist())
            rows["trajectory_global"].append(
                to_global(local, (s["origin_x"], s["origin_y"]), s["rotation"]).reshape(-1).tolist()
            )
    pq.write_table(pa.table(rows), run / "predictions_mini_val.parquet")
    return run


def test_qualitative_scenes_in_both_frames_agree(tmp_path: Path) -> None:
    from trajbench.schema import to_global

    run = _fake_run(tmp_path)
    local = report.qualitative_scenes(run, "mini_val", 2, seed=1)
    world = report.qualitative_scenes(run, "mini_val", 2, seed=1, frame="global")
    assert [s.sample_id for s in local] == [s.sample_id for s in world] and len(local) == 2
    from trajbench.data import ShardDataset

    sample = {s["sample_id"]: s for s in ShardDataset(tmp_path / "shards", "mini_val").samples}[
        local[0].sample_id
    ]
    origin, rotation = (sample["origin_x"], sample["origin_y"]), sample["rotation"]
    np.testing.assert_allclose(
        to_global(local[0].predictions, origin, rotation), world[0].predictions, atol=1e-3
    )
    np.testing.assert_allclose(
        to_global(local[0].future, origin, rotation), world[0].future, atol=1e-3
    )
    np.testing.assert_allclose(
        local[0].predictions[0], local[0].future, atol=1e-5
    )  # mode 0 = ground truth
    assert local[0].probabilities.tolist() == pytest.approx([0.5, 0.3, 0.2])
    assert len(local[0].neighbors) == 2 and local[0].lanes


def test_plot_command_writes_one_png_per_sample(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from trajbench.cli import _app

    run = _fake_run(tmp_path)
    result = CliRunner().invoke(
        _app, ["plot", "--run", str(run), "--samples", "3", "--out", str(tmp_path / "fig")]
    )
    assert result.exit_code == 0, result.output
    pngs = sorted((tmp_path / "fig").glob("*.png"))
    assert len(pngs) == 3 and all(p.read_bytes()[:4] == b"\x89PNG" for p in pngs)
    bad = CliRunner().invoke(
        _app, ["plot", "--run", str(run), "--samples", "0", "--out", str(tmp_path / "x")]
    )
    assert bad.exit_code != 0 and "--samples must be >= 1" in str(bad.exception)


def test_a_synthetic_dataroot_converted_as_nuscenes_is_labelled_synthetic(tmp_path: Path) -> None:
    root = _manifest(
        tmp_path,
        "nuscenes",
        {"train": 5, "val": 2},
        nuscenes_version="v1.0-trainval",
        data_source="synthetic nuScenes-format dataroot",
    )
    found = provenance.data_source(root)
    assert (found.kind, found.label) == ("synthetic", provenance.DATA_SOURCE_SYNTHETIC)


@pytest.mark.parametrize("samples", ["0", "-3"])
def test_plot_rejects_bad_samples_before_evaluating(
    tmp_path: Path,
    samples: str,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    import sys

    from trajbench import cli

    run = _fake_run(tmp_path)
    (run / "predictions_mini_val.parquet").unlink()  # plot would evaluate first
    before = sorted(p.name for p in run.iterdir())
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "trajbench",
            "plot",
            "--run",
            str(run),
            "--samples",
            samples,
            "--out",
            str(tmp_path / "f"),
        ],
    )
    with pytest.raises(SystemExit) as exit_info:
        cli.app()
    assert exit_info.value.code == 2
    assert "--samples must be >= 1" in capsys.readouterr().err
    assert sorted(p.name for p in run.iterdir()) == before and not (tmp_path / "f").exists()


def _interval_table() -> Table:
    from trajbench.eval.bootstrap import Interval

    columns = [
        Column("model", "Model", kind="text", group=""),
        Column("delta", "Δ minADE_5 vs Traj-LLM [95% CI]", r"$\Delta$", kind="interval"),
        Column("ci", "minADE_5 [95% CI]", rank=False),
    ]
    rows = [
        Row({"model": "Traj-LLM", "delta": None, "ci": Interval(1.0, 0.9, 1.1)}),
        Row({"model": "w/o LLM", "delta": Interval(0.2, 0.05, 0.31), "ci": None}),
        Row({"model": "w/o LoRA", "delta": Interval(0.01, -0.04, 0.06), "ci": None}),
    ]
    return Table("iv", "Intervals", columns, rows, PROV)


def test_interval_cells_mark_differences_that_exclude_zero(tmp_path: Path) -> None:
    table = _interval_table()
    md = report.to_markdown(table)
    assert "| w/o LLM | +0.200 [+0.050, +0.310] † |" in md
    assert "| w/o LoRA | +0.010 [-0.040, +0.060] |" in md  # straddles zero: no dagger
    assert "1.000 [0.900, 1.100]" in md and "excludes zero" in md  # unsigned; legend line
    tex = report.to_latex(table)
    assert r"+0.200 [+0.050, +0.310]$^\dagger$" in tex and r"$^\dagger$ the 95 \%" in tex
    assert "w/o LoRA & +0.010 [$-$0.040, +0.060] & -" in tex  # a real minus sign
    frame = pd.read_csv(report.write_table(table, tmp_path)["csv"])
    assert list(frame.columns[:4]) == ["model", "delta", "delta_low", "delta_high"]
    assert frame.loc[1, "delta_low"] == pytest.approx(0.05) and np.isnan(frame.loc[0, "delta"])
    data = report.to_json(table)
    assert data["rows"][1]["delta"]["excludes_zero"] is True
    assert data["rows"][2]["delta"]["excludes_zero"] is False
    assert "delta" not in data["highlights"]  # intervals are never ranked


def test_fewshot_figure_draws_bands_and_the_reference_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from trajbench.eval.bootstrap import Interval

    drawn: list[object] = []

    def keep(figure: object, stem: Path, *formats: object, **provenance: object) -> list[Path]:
        drawn.append(figure)
        return []

    # fewshot_figure saves through its own module's save_figure
    monkeypatch.setattr(report.figures, "save_figure", keep)
    points = [
        report.CurvePoint(
            r,
            {m: Stat.of([v, v + 0.1]) for m in ("minADE", "minFDE", "MR_endpoint")},
            {m: Interval(v, v - 0.2, v + 0.3) for m in ("minADE", "minFDE", "MR_endpoint")},
        )
        for r, v in ((0.1, 2.0), (0.5, 1.5))
    ]
    paper = {0.1: {"minADE": 3.26, "MR": 0.72}, 0.5: {"minADE": 1.30, "MR": 0.44}}
    report.fewshot_figure(
        5, points, None, paper, {"MR": 0.41}, PROV, tmp_path / "f", reference={"minADE": 3.0}
    )
    (figure,) = drawn
    axes = figure.axes  # type: ignore[attr-defined]
    bands = [c for c in axes[0].collections if c.get_label() == "95 % bootstrap interval"]
    assert len(bands) == 1
    low, high = (
        bands[0].get_paths()[0].vertices[:, 1].min(),
        bands[0].get_paths()[0].vertices[:, 1].max(),
    )
    assert (low, high) == pytest.approx((1.3, 2.3))
    labels = [line.get_label() for line in axes[0].lines]
    assert "constant velocity (baseline)" in labels
    assert "constant velocity (baseline)" not in [line.get_label() for line in axes[1].lines]
    # the paper's MR (its endpoint convention) is drawn on the MR (endpoint) panel
    published = [line for line in axes[2].lines if line.get_label().startswith("paper (published")]
    assert published and list(published[0].get_ydata()) == [0.72, 0.44]
    assert any(line.get_label() == "paper, 100% data" for line in axes[2].lines)


def test_run_details_and_the_selection_statement(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from trajbench.report import tables

    def run(name: str, done: dict[str, object], config: dict[str, object]) -> Path:
        folder = tmp_path / name
        atomic_write_json(folder / "DONE", done)
        atomic_write_json(folder / "config.json", config)
        return folder

    selected = run(
        "sel",
        {"converged": False, "selection_split": "train_val"},
        {"run": {"training": {"select_split": "train_val", "report_split": "val"}}},
    )
    last = run(
        "last",
        {"converged": True, "selection_split": None},
        {"run": {"training": {"select_split": "none"}}, "data": {"selection_split": None}},
    )
    unknown = run("unknown", {}, {"run": {}})
    # DONE without the key: config.json's split counts, its "none" means no selection
    unfinished = run("unfinished", {}, {"data": {"selection_split": "train_val"}})
    option = run("option", {"best_epoch": 1}, {"run": {"training": {"select_split": "none"}}})
    details = {p.name: tables.run_details(p) for p in (selected, last, unknown, unfinished, option)}
    assert details["unfinished"] == {"converged": None, "selection_split": "train_val"}
    assert details["option"] == {"converged": None, "selection_split": None}
    assert details["unknown"]["selection_split"] == tables.UNKNOWN_SELECTION
    assert details["sel"] == {"converged": False, "selection_split": "train_val"}
    assert details["last"] == {"converged": True, "selection_split": None}
    (unknown / "DONE").write_text('{"converged": tr')  # a damaged record is named, not guessed
    with pytest.raises(DataError, match="DONE"):
        tables.run_details(unknown)

    def results(name: str, n: int = 1) -> list[SimpleNamespace]:
        return [SimpleNamespace(**details[name]) for _ in range(n)]

    assert (
        tables.selection_text(results("sel"), "val")
        == "best checkpoint on train_val; reported on val"
    )
    assert tables.selection_text(results("last"), "val") == (
        "last checkpoint, no selection split; reported on val"
    )
    itself = [SimpleNamespace(converged=None, selection_split="val")]
    assert "the reported split itself" in tables.selection_text(itself, "val")
    assert tables.selection_text(results("unknown"), "val").startswith("checkpoint selection not")
    flags = [SimpleNamespace(converged=c) for c in (True, False, True)]
    assert tables.converged_text(flags) == "no (1 of 3 seeds)"
    assert tables.converged_text(flags[:1]) == "yes" and tables.converged_text(flags[1:2]) == "no"
    assert tables.converged_text([SimpleNamespace(converged=None)]) is None


def test_latex_escapes_the_signs_the_tables_print() -> None:
    assert report.latex_escape("1.0 ± 0.1, Δ 2 †") == r"1.0 $\pm$ 0.1, $\Delta$ 2 $^\dagger$"
