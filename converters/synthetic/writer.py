"""Writing a dataroot: :func:`write_dataroot` / :func:`write_dataroot_summary`.

Maps for the locations used, logs, scenes simulated and streamed table by table into
their JSON files, the static tables, the map-expansion and semantic-prior files,
``prediction_scenes.json``, ``SYNTHETIC.json`` and ``SYNTHETIC_STATS.json``. Every file
goes through the atomic writers of :mod:`trajbench.schema` (temporary name + rename).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from trajbench.converters.synthetic.config import SynthConfig, SynthSummary
from trajbench.converters.synthetic.names import (
    LOCATION_CYCLE,
    LOCATIONS,
    MARKER_FILE,
    PREDICTION_FILE,
    STATS_FILE,
    prediction_split_scenes,
    scene_priority,
)
from trajbench.converters.synthetic.network import _Tokens
from trajbench.converters.synthetic.records import _scene_records, _sensor_records, _static_tables
from trajbench.converters.synthetic.road_map import build_map
from trajbench.converters.synthetic.scene import simulate_scene
from trajbench.converters.synthetic.stats import dataroot_stats
from trajbench.core.errors import ConfigError
from trajbench.schema import atomic_path, atomic_write_bytes

# Log start times (UTC seconds): Boston logs from 2018-07-23, Singapore from 2018-07-24.
_LOG_EPOCH = {"boston-seaport": 1532359000.0, "singapore": 1532400000.0}
SCENES_PER_LOG = 8


class _TableStream:
    """A JSON list written record batch by record batch to an open (temporary) file."""

    def __init__(self, file: IO[str]) -> None:
        self.file = file
        self.file.write("[")
        self.count = 0

    def extend(self, records: list[dict[str, Any]]) -> None:
        if not records:
            return
        text = json.dumps(records)
        self.file.write((",\n" if self.count else "\n") + text[1:-1])
        self.count += len(records)

    def end(self) -> None:
        """End the list (the file is renamed into place when its atomic write completes)."""
        self.file.write("\n]\n" if self.count else "]\n")


@contextlib.contextmanager
def _table_streams(table_dir: Path, names: Sequence[str]) -> Iterator[dict[str, _TableStream]]:
    """A :class:`_TableStream` per table ``<table_dir>/<name>.json``, each writing the
    temporary file of an :func:`~trajbench.schema.atomic_path`: all are renamed into place
    when the block completes (call ``end`` on each first), all removed on an error."""
    with contextlib.ExitStack() as files:
        streams: dict[str, _TableStream] = {}
        for name in names:
            tmp = files.enter_context(atomic_path(table_dir / f"{name}.json"))
            streams[name] = _TableStream(files.enter_context(open(tmp, "w", encoding="utf-8")))
        yield streams


def write_dataroot(out: Path, config: SynthConfig) -> Path:
    """Write a synthetic nuScenes dataroot under ``out``; returns ``out``.

    See the package docstring for what is written. Each file is written through a
    temporary name and renamed into place. Raises ConfigError for bad options or when
    ``out`` already holds a dataroot of this version and ``config.overwrite`` is False.
    """
    return write_dataroot_summary(out, config).dataroot_path


@dataclass
class _Written:
    summary: SynthSummary
    dataroot_path: Path


def write_dataroot_summary(
    out: Path, config: SynthConfig, progress: Callable[[int, int], None] | None = None
) -> _Written:
    """:func:`write_dataroot` that also returns the summary (``SYNTHETIC.json``)."""
    config.validate()
    out = Path(out)
    table_dir = out / config.version
    if (table_dir / "scene.json").exists() and not config.overwrite:
        raise ConfigError(
            f"{table_dir} already holds a dataroot; pass overwrite (--overwrite) to replace it"
        )
    names = scene_priority(config.version)[: config.scenes]
    locations = [
        config.location or LOCATION_CYCLE[p % len(LOCATION_CYCLE)] for p in range(len(names))
    ]
    used_locations = [loc for loc in LOCATIONS if loc in set(locations)]
    maps = {
        loc: build_map(loc, config.seed, config.grid, config.city_map) for loc in used_locations
    }
    token = _Tokens(np.random.default_rng([config.seed, 2]))
    static = _static_tables(token)
    lookups = {
        "category": {r["name"]: r["token"] for r in static["category"]},
        "attribute": {r["name"]: r["token"] for r in static["attribute"]},
    }
    cam_front = next(r["token"] for r in static["sensor"] if r["channel"] == "CAM_FRONT")

    # Logs: scenes of one location, in priority order, SCENES_PER_LOG to a log.
    log_of_scene: dict[int, int] = {}
    logs: list[dict[str, Any]] = []
    log_start: list[float] = []
    for loc in used_locations:
        places = [p for p in range(len(names)) if locations[p] == loc]
        for chunk_start in range(0, len(places), SCENES_PER_LOG):
            idx = len(logs)
            epoch = (
                _LOG_EPOCH["boston-seaport" if loc == "boston-seaport" else "singapore"]
                + 86400.0 * 3 * idx
                + 3600.0 * (idx % 7)
            )
            stamp = np.datetime64(int(epoch), "s").astype(object)
            tz = "-0400" if loc == "boston-seaport" else "+0800"
            vehicle = "n008" if loc == "boston-seaport" else "n015"
            logs.append(
                {
                    "token": token(),
                    "logfile": f"{vehicle}-{stamp:%Y-%m-%d-%H-%M-%S}{tz}",
                    "vehicle": vehicle,
                    "date_captured": f"{stamp:%Y-%m-%d}",
                    "location": loc,
                }
            )
            log_start.append(epoch)
            for p in places[chunk_start : chunk_start + SCENES_PER_LOG]:
                log_of_scene[p] = idx
    map_records: list[dict[str, Any]] = []
    for loc in used_locations:
        # fixed per location (as the real semantic-prior files are), whatever the seed
        t = hashlib.md5(f"trajbench-synthetic-map/{loc}".encode()).hexdigest()
        map_records.append(
            {
                "category": "semantic_prior",
                "token": t,
                "filename": f"maps/{t}.png",
                "log_tokens": [lg["token"] for lg in logs if lg["location"] == loc],
            }
        )

    prediction: dict[str, list[str]] = {}
    n_samples = n_annotations = n_instances = 0
    category_name = {r["token"]: r["name"] for r in static["category"]}
    per_category: dict[str, int] = {}
    scene_in_log: dict[int, int] = {}
    streamed = ("scene", "sample", "instance", "sample_annotation")
    sensor_tables = ("calibrated_sensor", "ego_pose", "sample_data")
    with _table_streams(table_dir, streamed + sensor_tables) as streams:
        order = sorted(range(len(names)), key=lambda p: names[p])
        for done, p in enumerate(order):
            rng = np.random.default_rng([config.seed, 1, p])
            scene_token = _Tokens(np.random.default_rng([config.seed, 3, p]))
            result = simulate_scene(maps[locations[p]], rng, config)
            li = log_of_scene[p]
            k = scene_in_log.get(li, 0)
            scene_in_log[li] = k + 1
            start_us = int(round((log_start[li] + 45.0 * k) * 1e6)) + int(
                rng.integers(0, 1_000_000)
            )
            scene, samples, instances, annotations, entries = _scene_records(
                names[p],
                result,
                start_us,
                logs[li]["token"],
                scene_token,
                lookups,
                rng,
                config.stationary_threshold_m,
            )
            streams["scene"].extend([scene])
            streams["sample"].extend(samples)
            streams["instance"].extend(instances)
            streams["sample_annotation"].extend(annotations)
            # after the scene's records: draws nothing from rng or the token streams
            calibrated, poses, data = _sensor_records(
                scene, samples, result, cam_front, logs[li]["logfile"]
            )
            streams["calibrated_sensor"].extend([calibrated])
            streams["ego_pose"].extend(poses)
            streams["sample_data"].extend(data)
            prediction[names[p]] = entries
            n_samples += len(samples)
            n_annotations += len(annotations)
            n_instances += len(instances)
            for inst in instances:
                cname = category_name[inst["category_token"]]
                per_category[cname] = per_category.get(cname, 0) + inst["nbr_annotations"]
            if progress is not None:
                progress(done + 1, len(names))
        for stream in streams.values():
            stream.end()

    tables: dict[str, list[dict[str, Any]]] = {
        **static,
        "log": logs,
        "map": map_records,
    }
    for name, records in tables.items():
        atomic_write_bytes(
            table_dir / f"{name}.json", (json.dumps(records, indent=1) + "\n").encode()
        )
    for rec in map_records:
        atomic_write_bytes(out / rec["filename"], b"")
    for loc, smap in maps.items():
        atomic_write_bytes(
            out / "maps" / "expansion" / f"{loc}.json", json.dumps(smap.json_obj).encode()
        )
    atomic_write_bytes(
        out / PREDICTION_FILE,
        (json.dumps(dict(sorted(prediction.items())), indent=1) + "\n").encode(),
    )

    split_scenes = prediction_split_scenes()
    per_split = {
        split: sum(len(prediction.get(s, [])) for s in members)
        for split, members in split_scenes.items()
    }
    summary = SynthSummary(
        dataroot=str(out),
        version=config.version,
        seed=config.seed,
        scenes=len(names),
        samples=n_samples,
        annotations=n_annotations,
        instances=n_instances,
        locations=used_locations,
        prediction_entries=per_split,
        config={k: v for k, v in asdict(config).items() if k != "overwrite"},
    )
    marker = {
        k: v for k, v in asdict(summary).items() if k != "dataroot"
    }  # no paths: byte-identical per seed
    atomic_write_bytes(out / MARKER_FILE, (json.dumps(marker, indent=1) + "\n").encode())
    n_entries = sum(len(v) for v in prediction.values())
    stats = dataroot_stats(out, config.version, maps, summary, per_category, n_entries)
    atomic_write_bytes(out / STATS_FILE, (json.dumps(stats, indent=1) + "\n").encode())
    return _Written(summary=summary, dataroot_path=out)
