"""``trajbench convert --source av2 ROOT --out OUT``: AV2 motion forecasting -> shards.

ROOT is laid out as AV2 ships it, ``ROOT/{train,val,test}/<scenario_id>/`` holding
``scenario_<scenario_id>.parquet`` and ``log_map_archive_<scenario_id>.json``; with
``split_mode="single"`` ROOT is one folder of scenario folders, all in the split named
by ``splits`` (e.g. ``--split-mode single --split val``). Scenarios stream: a shard's
worker reads its ``scenes_per_shard`` scenarios, writes their drivable areas
(``maps/<city>-<scenario_id>.drivable.wkb``, one map per scenario: each archive is the
scenario's own crop of the city) and rows; memory does not grow with the dataset.

The layout (every folder has both files under the names its id gives) is checked
before anything is written; a file's content when its shard is made. After a failure
in a fresh output folder nothing is left of it.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from trajbench import schema
from trajbench.converters.av2.map import read_map
from trajbench.converters.av2.samples import FLOAT_TYPE, SOURCE, TARGETS, scenario_rows
from trajbench.converters.av2.scenario import read_scenario
from trajbench.converters.common import (
    ConvertConfig,
    LaneMap,
    ShardJob,
    fingerprint_files,
    plan_shards,
    run_conversion,
    write_drivable_area,
)
from trajbench.core.errors import ConfigError, DataError
from trajbench.core.sources import SYNTHETIC_MARKER

AV2_SPLITS = ("train", "val", "test")
# AV2's test split ships no future: its samples have the future masked
SPLITS_WITHOUT_FUTURE = ("test",)
SPLIT_MODES = ("auto", "single")
MANIFEST_LABEL = "Argoverse 2 motion forecasting"
MANIFEST_SYNTHETIC_LABEL = "synthetic AV2-layout dataset"


def scenario_files(folder: Path) -> tuple[Path, Path]:
    """The scenario Parquet file and map archive of one scenario folder."""
    scenario_id = folder.name
    return (
        folder / f"scenario_{scenario_id}.parquet",
        folder / f"log_map_archive_{scenario_id}.json",
    )


def _check_folder(folder: Path) -> None:
    parquet, archive = scenario_files(folder)
    if not parquet.is_file():
        others = sorted(p.name for p in folder.glob("scenario_*.parquet"))
        found = f"; found {others[0]} (scenario id differs from the folder's)" if others else ""
        raise DataError(f"{folder}: scenario {folder.name}: missing {parquet.name}{found}")
    if not archive.is_file():
        others = sorted(p.name for p in folder.glob("log_map_archive_*.json"))
        found = f"; found {others[0]} (scenario id differs from the folder's)" if others else ""
        raise DataError(f"{folder}: scenario {folder.name}: missing map file {archive.name}{found}")


def discover(root: Path, split_mode: str, splits: Sequence[str]) -> dict[str, dict[str, Path]]:
    """split -> scenario id -> scenario folder, every folder's files checked."""
    if split_mode not in SPLIT_MODES:
        raise ConfigError(f"--split-mode for av2 must be one of {SPLIT_MODES}, got {split_mode!r}")
    if not root.is_dir():
        raise DataError(f"{root}: no such AV2 folder")
    if split_mode == "single":
        if len(splits) != 1 or splits[0] == "all":
            raise ConfigError("--split-mode single needs exactly one --split NAME")
        folders = {splits[0]: root}
    else:
        wanted = list(AV2_SPLITS) if list(splits) in ([], ["all"]) else list(splits)
        unknown = [s for s in wanted if s not in AV2_SPLITS]
        if unknown:
            raise ConfigError(f"AV2 splits are {list(AV2_SPLITS)}, got {unknown}")
        folders = {s: root / s for s in wanted if (root / s).is_dir()}
        if not folders:
            raise DataError(f"{root}: none of the split folders {wanted}")
    found: dict[str, dict[str, Path]] = {}
    for split, folder in folders.items():
        scenarios = {p.name: p for p in sorted(folder.iterdir()) if p.is_dir()}
        if not scenarios:
            raise DataError(f"{folder}: no scenario folders")
        for path in scenarios.values():
            _check_folder(path)
        found[split] = scenarios
    return found


def _extractor(
    folders: Mapping[str, Mapping[str, Path]],
    out: Path,
    targets: str,
    config: ConvertConfig,
) -> Callable[[ShardJob], list[dict[str, Any]]]:
    def extract(job: ShardJob) -> list[dict[str, Any]]:
        rows: list[dict[str, Any]] = []
        for scenario_id in job.scenes:
            folder = folders[job.split][scenario_id]
            parquet, archive = scenario_files(folder)
            scenario = read_scenario(parquet, scenario_id)
            av2_map = read_map(archive)
            location = f"{scenario.city}-{scenario_id}"
            lane_map = LaneMap.build(av2_map.lanes, config.lane_segment_points)
            rows += scenario_rows(
                scenario,
                lane_map,
                split=job.split,
                location=location,
                targets=targets,
                has_future=job.split not in SPLITS_WITHOUT_FUTURE,
                config=config,
                where=str(parquet),
            )
            write_drivable_area(out, location, av2_map.drivable_area)
        return rows

    return extract


def convert_av2(
    root: Path,
    out: Path,
    *,
    splits: Sequence[str] = ("all",),
    config: ConvertConfig | None = None,
    split_mode: str = "auto",
    targets: str = "focal",
    progress: bool = False,
) -> dict[str, Any]:
    """Convert an AV2 motion-forecasting folder (see the module docstring); returns the
    manifest."""
    config = config or ConvertConfig()
    if targets not in TARGETS:
        raise ConfigError(f"--targets must be one of {TARGETS}, got {targets!r}")
    root, out = Path(root), Path(out)
    folders = discover(root, split_mode, splits)
    files = [f for split in folders.values() for p in split.values() for f in scenario_files(p)]
    synthetic = (root / SYNTHETIC_MARKER).is_file()
    if synthetic:
        files.append(root / SYNTHETIC_MARKER)
    # the options are part of the fingerprint: another --targets into the same folder is
    # refused instead of mixing two datasets
    options = json.dumps({"targets": targets, "split_mode": split_mode}, sort_keys=True)
    fingerprint = hashlib.sha256((fingerprint_files(files, root) + options).encode()).hexdigest()
    jobs = plan_shards({s: list(v) for s, v in folders.items()}, config.scenes_per_shard)
    fresh = not out.exists()
    try:
        return run_conversion(
            out=out,
            source=SOURCE,
            source_label=f"AV2 {root}",
            jobs=jobs,
            extract=_extractor(folders, out, targets, config),
            config=config,
            fingerprint=fingerprint,
            extra_manifest={
                "data_source": MANIFEST_SYNTHETIC_LABEL if synthetic else MANIFEST_LABEL,
                "av2": {
                    "targets": targets,
                    "split_mode": split_mode,
                    "future_masked_splits": sorted(set(folders) & set(SPLITS_WITHOUT_FUTURE)),
                    "scenarios": {s: len(v) for s, v in sorted(folders.items())},
                },
            },
            progress=progress,
            time_grid=schema.AV2_GRID,
            float_type=FLOAT_TYPE,
        )
    except (DataError, ConfigError):
        if fresh and out.is_dir() and not (out / "manifest.json").exists():
            shutil.rmtree(out)  # a failed first run leaves nothing behind
        raise


class Av2Converter:
    """The :class:`~trajbench.converters.common.protocol.Converter` of AV2 motion-forecasting
    folders (:func:`convert_av2`); ``version`` is not used."""

    name = SOURCE
    option_names: tuple[str, ...] = ("split_mode", "targets")

    def convert(
        self,
        source: Path,
        out: Path,
        *,
        version: str,
        splits: Sequence[str],
        config: ConvertConfig,
        progress: bool,
        log: Callable[[str], None],
        options: Mapping[str, Any],
    ) -> dict[str, Any]:
        values = dict(options)
        return convert_av2(
            source,
            out,
            splits=splits,
            config=config,
            split_mode=values.get("split_mode", "auto"),
            targets=values.get("targets", "focal"),
            progress=progress,
        )


CONVERTER = Av2Converter()
