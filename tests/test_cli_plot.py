"""`trajbench plot`: one checkpoint's predictions, one colour per mode, agent types and the
drivable area as `inspect` draws them, `--sample ID`, a short title."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from shard_fixtures import write_shard_folder

from trajbench import report
from trajbench.core.errors import DataError
from trajbench.harness import experiment
from trajbench.harness.options import TrainingOptions

PLUGIN = "plugin_model.model:build"


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("data")
    shards = write_shard_folder(root / "shards", {"mini_train": 8, "mini_val": 4})  # with maps
    training = TrainingOptions(
        steps=2, batch_size=4, eval_every=2, max_agents=8, max_lanes=16, threads=1
    )
    config = experiment.RunConfig(
        str(shards), str(root / "run"), model=PLUGIN, k=3, training=training
    )
    run_dir = experiment.train(config, progress=False)
    experiment.evaluate(run_dir, split="mini_val", per_checkpoint=True)
    return run_dir


def test_scenes_carry_agent_types_the_drivable_area_and_a_short_title(run: Path) -> None:
    ids = report.qualitative_scenes(run, "mini_val", 4)
    wanted = ids[2].sample_id
    (scene,) = report.qualitative_scenes(run, "mini_val", 1, sample_ids=[wanted])
    assert scene.sample_id == wanted
    assert scene.title == f"{wanted}: {PLUGIN}, K=3, mini_val, checkpoint best"
    assert len(scene.neighbor_types) == len(scene.neighbors) > 0
    assert set(scene.neighbor_types) <= set(report.figures.AGENT_COLOURS)
    assert scene.drivable and all(ring.shape[1] == 2 for ring in scene.drivable)
    # agent frame: the target's current position is the origin, inside the drawn area
    from shapely.geometry import Point, Polygon

    assert any(Polygon(ring).buffer(1e-6).contains(Point(0.0, 0.0)) for ring in scene.drivable)
    with pytest.raises(DataError, match="no predictions for sample 'nope'"):
        report.qualitative_scenes(run, "mini_val", 1, sample_ids=["nope"])
    with pytest.raises(DataError, match="trajbench evaluate --run .* --checkpoint last"):
        report.qualitative_scenes(run, "mini_val", 1, checkpoint="last")


def test_plot_draws_the_named_sample(
    run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from trajbench import cli

    wanted = report.qualitative_scenes(run, "mini_val", 4)[1].sample_id
    argv = ["trajbench", "plot", "--run", str(run), "--out", str(tmp_path), "--sample", wanted]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as exit_info:
        cli.app()
    assert exit_info.value.code in (None, 0)
    assert [p.name for p in tmp_path.iterdir()] == [f"{report.safe_file_name(wanted)}.png"]
