"""Seeded fuzzing of the ScenarioNet and nuScenes readers under a memory limit.

Each case takes a valid record and replaces one value, found by a random walk into the
nested structure, with a random value of another type or range (None, booleans, huge
and negative integers, NaN, infinities, complex numbers, text with terminal escapes,
bytes, lists, dicts, arrays of other shapes). The readers must either refuse it with a
:class:`~trajbench.core.errors.TrajbenchError` (one line) or accept it and produce
data that is right: finite, unique sample ids, time running forward. One case in
eight converts the whole scenario with the CLI's converter into a fresh folder and
checks that nothing appears outside it. The cases run in a subprocess whose address
space is limited with ``resource.setrlimit`` (:data:`MEMORY_LIMIT`), so an allocation
derived from the input that is not bounded fails the test instead of the machine.
"""

from __future__ import annotations

import copy
import json
import os
import random
import resource
import subprocess
import sys
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from trajbench.converters.synthetic import SynthConfig

MEMORY_LIMIT = 3 << 30  # bytes of address space for the fuzzing process
SCENARIONET_CASES = 200
NUSCENES_CASES = 100
SEED = 20240611
# the nuScenes dataroot the nuScenes cases mutate (see _fuzz_main)
TEMPLATE = SynthConfig(scenes=1, seed=11, grid=2, keyframes_min=20, keyframes_max=20)


def _values(rng: random.Random) -> list[Any]:
    return [
        None,
        True,
        0,
        -1,
        10**20,
        2**63,
        1e308,
        float("nan"),
        float("inf"),
        -float("inf"),
        1 + 2j,
        "",
        "x",
        "../../ESCAPED",
        "/tmp/ESCAPED",
        "\x1b]0;PWNED\x07\x1b[2J",
        "y" * 300,
        b"id",
        [],
        [1, 2],
        ["a", "a"],
        [[1.0, 2.0]] * 3,
        {},
        {"token": "t"},
        np.zeros((0, 2)),
        np.full((4, 2), np.nan),
        np.zeros((3, 3, 3)),
        np.array(["a", "b"]),
        np.array([1 + 1j, 2]),
        rng.uniform(-1e6, 1e6),
        rng.randint(-10, 10**6),
    ]


def _paths(value: Any, prefix: tuple[Any, ...] = (), depth: int = 0) -> list[tuple[Any, ...]]:
    """Every path (keys / indices) to a value inside nested dicts and lists (arrays are leaves)."""
    found = [prefix] if prefix else []
    if depth > 6:
        return found
    if isinstance(value, dict):
        for key in value:
            found += _paths(value[key], (*prefix, key), depth + 1)
    elif isinstance(value, list) and len(value) <= 64:
        for i, item in enumerate(value):
            found += _paths(item, (*prefix, i), depth + 1)
    return found


def _set(target: Any, path: tuple[Any, ...], value: Any) -> None:
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value


def _mutate(record: Any, rng: random.Random) -> tuple[Any, str]:
    mutated = copy.deepcopy(record)
    paths = _paths(mutated)
    path = rng.choice(paths)
    value = rng.choice(_values(rng))
    _set(mutated, path, copy.deepcopy(value))
    return mutated, f"{'/'.join(map(str, path))} = {value!r}"[:160]


def _check_rows(rows: list[dict[str, Any]], what: str) -> None:
    """Accepted data must be right: unique ids, finite numbers, forward time."""
    ids = [row["sample_id"] for row in rows]
    assert len(ids) == len(set(ids)), f"{what}: duplicate sample ids"
    for row in rows:
        for key, value in row.items():
            array = np.asarray(value)
            if array.dtype.kind in "fc":
                assert np.all(np.isfinite(array)), f"{what}: non-finite {key}"
            if array.dtype.kind in "iu" and key == "timestamp":
                assert 0 <= int(array) < 2**62, f"{what}: timestamp {int(array)}"


def _scenarionet_case(raw: dict[str, Any], work: Path, full: bool) -> str:
    import pickle

    from trajbench.converters.common import ConvertConfig
    from trajbench.converters.scenarionet import convert_scenarionet
    from trajbench.converters.scenarionet.drivable import scenario_drivable_area
    from trajbench.converters.scenarionet.lanes import build_lane_inputs, lane_records
    from trajbench.converters.scenarionet.scenario import parse_scenario
    from trajbench.converters.scenarionet.selection import SelectionRules, scenario_samples

    config = ConvertConfig()
    scenario = parse_scenario(raw, "case.pkl", "case.pkl")
    steps = np.diff(scenario.timestamps_us)
    assert np.all(steps > 0), "time does not run forward"
    if scenario.keyframe_timestamps is not None:
        assert np.all(np.diff(scenario.keyframe_timestamps) > 0), "keyframes not forward"
    if scenario.sdc_id is not None:
        assert scenario.sdc_id in scenario.tracks, "sdc_id names no track"
    lanes = lane_records(scenario.map_features, config.lane_resolution, "case.pkl")
    build_lane_inputs(lanes)
    scenario_drivable_area(scenario.map_features, lanes, "case.pkl")
    rows = scenario_samples(scenario, "test", config, SelectionRules(), "case.pkl")
    _check_rows(rows, "scenarionet")
    if full:
        source = work / "source"
        source.mkdir()
        (source / "case.pkl").write_bytes(pickle.dumps(raw, protocol=4))
        convert_scenarionet(
            source, work / "out", config, split_mode="single", splits=("test",), progress=False
        )
    return "accepted"


def _nuscenes_case(root: Path, table: str, records: Any) -> str:
    from trajbench.converters.common import ConvertConfig
    from trajbench.converters.nuscenes import convert_nuscenes

    version = root / "v1.0-trainval"
    path = version / f"{table}.json" if not table.startswith("map:") else None
    if path is None:
        path = root / "maps" / "expansion" / table[4:]
    path.write_text(json.dumps(records, default=_json_default))
    out = root.parent / "out"
    convert_nuscenes(root, out, splits=("train_val",), config=ConvertConfig(), progress=False)
    return "accepted"


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, complex):
        return str(value)
    if isinstance(value, bytes):
        return value.decode("latin-1")
    raise TypeError(type(value))


def _fuzz_main(work: str) -> None:
    """The fuzzing loop (in the limited subprocess); prints one JSON summary line."""
    import shutil

    from scenarionet_fixtures import nuscenes_like

    from trajbench.converters.common import ConvertConfig
    from trajbench.converters.nuscenes import convert_nuscenes
    from trajbench.converters.synthetic import write_dataroot
    from trajbench.core.errors import TrajbenchError

    rng = random.Random(SEED)
    base = Path(work)
    counts = {"cases": 0, "refused": 0, "accepted": 0}
    failures: list[str] = []

    def run(label: str, call: Any, sandbox: Path) -> None:
        counts["cases"] += 1
        before = set(os.listdir(base))
        try:
            counts[call()] += 1
        except TrajbenchError as error:
            text = str(error)
            if "\n" in text or "\x1b" in text.replace("\\x1b", ""):
                failures.append(f"{label}: message not one escaped line: {text[:200]!r}")
            counts["refused"] += 1
        except AssertionError as error:
            failures.append(f"{label}: accepted wrong data: {error}")
        except Exception:
            failures.append(f"{label}: traceback {traceback.format_exc(limit=3)[-600:]}")
        if set(os.listdir(base)) - before - {sandbox.name}:
            failures.append(f"{label}: wrote outside its folder: {set(os.listdir(base)) - before}")
        shutil.rmtree(sandbox, ignore_errors=True)

    valid = nuscenes_like("scene-fuzz", t=61)
    for i in range(SCENARIONET_CASES):
        raw, what = _mutate(valid, rng)
        sandbox = base / f"sn{i}"
        sandbox.mkdir()
        full = i % 8 == 0

        def case(raw: Any = raw, sandbox: Path = sandbox, full: bool = full) -> str:
            return _scenarionet_case(raw, sandbox, full)

        run(f"scenarionet {what}", case, sandbox)

    template = base / "template"
    # one scene on a 2 x 2 grid of intersections, 20 keyframes: every table and map layer
    # the converter reads, with a map a fifth the size of the default 5 x 5 grid's, so
    # that each case's full conversion (copy, parse, build the map) stays cheap
    write_dataroot(template, TEMPLATE)
    manifest = convert_nuscenes(
        template,
        base / "template-out",
        splits=("train_val",),
        config=ConvertConfig(),
        progress=False,
    )
    counts["template_samples"] = int(manifest["splits"]["train_val"]["samples"])
    shutil.rmtree(base / "template-out")
    tables = ["sample", "scene", "log", "instance", "category", "sample_annotation"]
    maps = sorted(p.name for p in (template / "maps" / "expansion").glob("*.json"))
    for i in range(NUSCENES_CASES):
        table = rng.choice(tables + [f"map:{m}" for m in maps])
        source = (
            template / "maps" / "expansion" / table[4:]
            if table.startswith("map:")
            else template / "v1.0-trainval" / f"{table}.json"
        )
        records = json.loads(source.read_text())
        if isinstance(records, list):  # one record of the table
            index = rng.randrange(len(records))
            records[index], what = _mutate(records[index], rng)
        else:  # one layer record of the map
            layer = rng.choice(["lane", "lane_connector", "polygon", "drivable_area", "node"])
            index = rng.randrange(len(records[layer]))
            records[layer][index], what = _mutate(records[layer][index], rng)
        sandbox = base / f"ns{i}"
        shutil.copytree(template, sandbox / "root")

        def nuscenes(sandbox: Path = sandbox, table: str = table, records: Any = records) -> str:
            return _nuscenes_case(sandbox / "root", table, records)

        run(f"nuscenes {table} {what}", nuscenes, sandbox)
    print(json.dumps({"counts": counts, "failures": failures}))


def _limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))


def test_fuzzed_records_are_refused_or_right(tmp_path: Path) -> None:
    here = Path(__file__).parent
    script = f"import sys; sys.path.insert(0, {str(here)!r}); import test_fuzz_readers as f; f._fuzz_main({str(tmp_path)!r})"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        preexec_fn=_limit_memory,
        env=env,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    print(json.dumps(summary["counts"]))  # shown with pytest -s
    counts = summary["counts"]
    assert counts["cases"] == SCENARIONET_CASES + NUSCENES_CASES
    assert counts["template_samples"] > 0  # the unmutated nuScenes template gives samples
    assert counts["refused"] > 0 and counts["accepted"] > 0  # both outcomes are exercised
    assert not summary["failures"], "\n".join(summary["failures"][:20])
