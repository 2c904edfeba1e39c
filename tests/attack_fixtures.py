"""Hostile-input fixtures: a 3-scene synthetic dataroot, its ScenarioNet export, one edit.

:func:`edited_scenarionet` copies the export and applies one edit to the scenario dict
of its first scene (loaded with the restricted unpickler); :func:`refused` runs a CLI
command in-process and checks the contract for bad input: exit code 2, one ``error:``
line naming the file and the record, no traceback; :func:`Sandbox` records every file
under the test's folder first, so a test can check that nothing was written outside
``--out`` and nothing that was there before was removed.
"""

from __future__ import annotations

import os
import pickle
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from trajbench.cli import app
from trajbench.converters.scenarionet.export import nuscenes_dataroot_to_scenarionet
from trajbench.converters.scenarionet.unpickler import load_pickle
from trajbench.converters.synthetic import SynthConfig, write_dataroot

VERSION = "v1.0-trainval"
FIRST_SCENE = f"sd_nuscenes_{VERSION}_scene-0061.pkl"


def make_dataroot(folder: Path) -> Path:
    """The fresh 3-scene `trajbench synth` dataroot (seed 0) of the attack."""
    return write_dataroot(folder, SynthConfig(scenes=3, seed=0))


def make_scenarionet(dataroot: Path, folder: Path) -> Path:
    nuscenes_dataroot_to_scenarionet(dataroot, VERSION, folder)
    return folder


def edited_scenarionet(base: Path, folder: Path, edit: Callable[[dict[str, Any]], Any]) -> Path:
    """A copy of the export ``base`` in ``folder`` whose first scenario had ``edit`` applied."""
    shutil.copytree(base, folder)
    path = folder / FIRST_SCENE
    scenario = load_pickle(path)
    edit(scenario)
    with open(path, "wb") as handle:
        pickle.dump(scenario, handle, protocol=4)
    return folder


def first_lane(scenario: dict[str, Any]) -> dict[str, Any]:
    """The first (by id) lane feature of a scenario dict."""
    features = scenario["map_features"]
    token = sorted(k for k, v in features.items() if str(v.get("type", "")).startswith("LANE_"))[0]
    return features[token]


def first_track(scenario: dict[str, Any]) -> dict[str, Any]:
    return scenario["tracks"][sorted(scenario["tracks"])[0]]


def run_cli(
    args: list[str], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> tuple[int, str]:
    """Run ``trajbench ARGS`` in this process: (exit code, stderr)."""
    monkeypatch.setattr(sys, "argv", ["trajbench", *args])
    capsys.readouterr()
    try:
        app()
        code = 0
    except SystemExit as done:
        code = int(done.code or 0)
    return code, capsys.readouterr().err


def refused(
    args: list[str],
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    *needles: str,
) -> str:
    """The command exits 2 with one ``error:`` line holding every needle, no traceback,
    and no raw control character (input is printed escaped)."""
    code, err = run_cli(args, monkeypatch, capsys)
    assert code == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), err
    assert "Traceback" not in err and "\x1b" not in err and "\x07" not in err, err
    for needle in needles:
        assert needle in err, (needle, err)
    return err


class Sandbox:
    """Every file and folder under ``root`` (and the working directory, moved there)
    when made; :meth:`check` asserts that only paths under ``allowed`` appeared and
    nothing was removed or changed."""

    def __init__(self, root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
        self.root = root
        self.cwd = root / "cwd"
        self.cwd.mkdir(exist_ok=True)
        monkeypatch.chdir(self.cwd)
        self.before = self._snapshot()

    def _snapshot(self) -> dict[str, tuple[int, int]]:
        found = {}
        for folder, dirs, files in os.walk(self.root):
            for name in [*dirs, *files]:
                path = Path(folder) / name
                info = path.lstat()
                found[str(path.relative_to(self.root))] = (info.st_mode, info.st_size)
        return found

    def check(self, *allowed: Path) -> None:
        after = self._snapshot()
        removed = sorted(set(self.before) - set(after))
        assert not removed, f"pre-existing paths removed: {removed}"
        tops = [str(Path(a).relative_to(self.root)) for a in allowed]
        new = [
            p
            for p in sorted(set(after) - set(self.before))
            if not any(p == t or p.startswith(t + os.sep) for t in tops)
        ]
        assert not new, f"written outside --out: {new}"


def convert_args(source: Path, out: Path, *extra: str) -> list[str]:
    return [
        "convert",
        "--source",
        "scenarionet",
        str(source),
        "--out",
        str(out),
        "--no-progress",
        *extra,
    ]


def nuscenes_args(root: Path, out: Path, *extra: str) -> list[str]:
    return [
        "convert",
        str(root),
        "--split",
        "train_val",
        "--out",
        str(out),
        "--no-progress",
        *extra,
    ]
