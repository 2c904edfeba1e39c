"""Bad AV2 input: one line naming the file and the record, exit 2, nothing written."""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.av2_fixtures import av2_schema, make_scenario, write_scenario
from trajbench.cli import app

ID = "00000042-0000-4000-8000-00000000002a"


def _cli(root: Path, out: Path, monkeypatch: pytest.MonkeyPatch, capsys: Any) -> str:
    monkeypatch.setattr(
        sys,
        "argv",
        ["trajbench", "convert", "--source", "av2", str(root), "--out", str(out), "--no-progress"],
    )
    with pytest.raises(SystemExit) as done:
        app()
    assert done.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error:"), err
    assert not out.exists()  # nothing half-written
    return " ".join(err.split())


def _without_focal(s: Any) -> Any:
    return dataclasses.replace(s, tracks=[t for t in s.tracks if t.track_id != "focal"])


def _nan_position(s: Any) -> Any:
    focal = next(t for t in s.tracks if t.track_id == "focal")
    focal.object_states[12].position = (float("nan"), 3.0)
    return s


def _short_clock(s: Any) -> Any:
    return dataclasses.replace(s, timestamps_ns=s.timestamps_ns[:100])


CASES: list[tuple[str, Callable[[Any], Any], Callable[[Path], None], str]] = [
    ("no focal track", _without_focal, lambda f: None, "no focal track"),
    ("NaN position", _nan_position, lambda f: None, "track focal timestep 12: non-finite position"),
    ("timesteps", _short_clock, lambda f: None, "100 timesteps, AV2 has 110"),
    (
        "missing map",
        lambda s: s,
        lambda f: (f / f"log_map_archive_{ID}.json").unlink(),
        f"missing map file log_map_archive_{ID}.json",
    ),
    (
        "file id differs from folder",
        lambda s: s,
        lambda f: (f / f"scenario_{ID}.parquet").rename(f / "scenario_other.parquet"),
        "found scenario_other.parquet (scenario id differs from the folder's)",
    ),
]


@pytest.mark.parametrize(
    "name, edit_scenario, edit_folder, message", CASES, ids=[c[0] for c in CASES]
)
def test_bad_scenario_is_refused(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: Any,
    name: str,
    edit_scenario: Callable[[Any], Any],
    edit_folder: Callable[[Path], None],
    message: str,
) -> None:
    root = tmp_path / "root"
    write_scenario(root / "train", make_scenario("00000001-0000-4000-8000-000000000001", 1), 1)
    folder = write_scenario(root / "train", edit_scenario(make_scenario(ID, 42)), 42)
    edit_folder(folder)
    err = _cli(root, tmp_path / "out", monkeypatch, capsys)
    assert message in err and ID in err, err


def test_scenario_id_in_file_differs_from_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: Any
) -> None:
    root = tmp_path / "root"
    folder = write_scenario(
        root / "train", make_scenario("11111111-0000-4000-8000-000000000000", 3), 3
    )
    wrong = folder.parent / ID
    wrong.mkdir()
    for path in folder.iterdir():
        path.rename(wrong / path.name.replace(folder.name, ID))
    folder.rmdir()
    err = _cli(root, tmp_path / "out", monkeypatch, capsys)
    assert f"scenario_{ID}.parquet" in err
    assert "scenario_id '11111111-0000-4000-8000-000000000000' differs from its folder's" in err


def test_focal_track_with_too_few_observed_steps(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: Any
) -> None:
    root = tmp_path / "root"
    write_scenario(root / "val", make_scenario(ID, 5, focal_steps=40), 5)
    err = _cli(root, tmp_path / "out", monkeypatch, capsys)
    assert (
        f"scenario_{ID}.parquet" in err
        and "focal track focal has 40 observed steps of the 50" in err
    )


def test_the_av2_fixtures_are_what_av2_writes() -> None:
    scenario = make_scenario(ID, 9)
    assert isinstance(scenario, av2_schema.ArgoverseScenario)
    assert len(scenario.timestamps_ns) == 110
    assert np.isfinite(scenario.tracks[0].object_states[0].position).all()
