"""`trajbench inspect`: summary statistics and sample plots of a shard folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scenarionet_fixtures import nuscenes_like, write_scenarios
from typer.testing import CliRunner

from trajbench.cli import _app
from trajbench.converters.common import ConvertConfig
from trajbench.converters.scenarionet import convert_scenarionet
from trajbench.core.errors import ConfigError, DataError
from trajbench.harness.shard_summary import choose_indices, plot_samples, summarize, summary_table

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("inspect")
    folder = write_scenarios(
        root / "src", [nuscenes_like("scene-0061"), nuscenes_like("scene-0553")]
    )
    convert_scenarionet(folder, root / "out", ConvertConfig(), progress=False)
    return root / "out"


def test_summary_counts_history_and_speed(shards: Path) -> None:
    summary = summarize(shards)
    assert summary.data_source == "synthetic nuScenes-format dataroot via ScenarioNet"
    assert summary.schema_version == "2.0" and summary.lane_segment_points == 10
    (split,) = summary.splits
    assert split.split == "mini_train" and split.samples == 58  # 29 keyframes x 2 scenes
    # keyframes 0, 5, 10, 15 have 1, 2, 3, 4 history points; the other 25 all 5
    assert split.history_points == {1: 2, 2: 2, 3: 2, 4: 2, 5: 50}
    assert split.speed_samples == 56  # every sample with a previous point
    assert split.speed_mean == pytest.approx(8.0, abs=1e-3)  # the car drives 8 m/s
    assert split.speed_percentiles[10] == pytest.approx(8.0, abs=1e-3)
    # neighbours within 50 m: the parked car at (60, -3.5) and the walker (30, -8 + 0.1 s)
    steps = np.arange(0, 141, 5)
    car_x = 0.8 * steps
    near = (np.hypot(60 - car_x, 3.5) <= 50).astype(int) + (
        np.hypot(30 - car_x, -8 + 0.1 * steps) <= 50
    )
    assert (split.agents.min, split.agents.max) == (near.min(), near.max())
    assert split.agents.mean == pytest.approx(near.mean())
    assert split.lanes.min > 0 and split.labelled_share == 1.0
    assert 0.0 < split.connector_share < 1.0
    assert summary_table(summary).row_count == 12
    with pytest.raises(DataError, match="no split"):
        summarize(shards, ["val"])


def test_plots_are_deterministic_small_pngs(shards: Path, tmp_path: Path) -> None:
    first = plot_samples(shards, None, 2, tmp_path / "a")
    assert [p.name for p in first] == [
        "000_car_scene-0061-step000.png",
        "001_car_scene-0061-step005.png",
    ]
    seeded = plot_samples(shards, "mini_train", 2, tmp_path / "b", seed=1)
    again = plot_samples(shards, "mini_train", 2, tmp_path / "c", seed=1)
    assert [p.name for p in seeded] == [p.name for p in again]
    assert [p.read_bytes() for p in seeded] == [p.read_bytes() for p in again]
    for path in first + seeded:
        data = path.read_bytes()
        assert data.startswith(PNG) and 10_000 < len(data) < 200_000
    chosen = plot_samples(shards, None, 0, tmp_path / "d", sample_ids=["car_scene-0553-step070"])
    assert [p.name for p in chosen] == ["000_car_scene-0553-step070.png"]
    with pytest.raises(DataError, match="no sample"):
        plot_samples(shards, None, 0, tmp_path / "e", sample_ids=["nope"])


def test_choose_indices() -> None:
    assert choose_indices(10, 3) == [0, 1, 2]
    assert choose_indices(2, 5) == [0, 1]
    picked = choose_indices(100, 5, seed=0)
    assert (
        picked == sorted(picked)
        and len(set(picked)) == 5
        and picked == choose_indices(100, 5, seed=0)
    )
    assert picked != choose_indices(100, 5, seed=1)
    assert not np.array_equal(picked, list(range(5)))


def test_cli(shards: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    result = runner.invoke(_app, ["inspect", str(shards), "--plot", "1", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert "mini_train" in result.output and "58" in result.output
    assert len(list(tmp_path.glob("*.png"))) == 1
    result = runner.invoke(_app, ["inspect", str(shards), "--plot", "1"])
    assert isinstance(result.exception, ConfigError)
