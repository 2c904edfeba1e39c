"""A ScenarioNet folder -> trajbench shards: discover, survey, split, convert (package docstring)."""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import shapely
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn
from rich.text import Text

from trajbench.converters.common import (
    ConvertConfig,
    ShardJob,
    fingerprint_files,
    plan_shards,
    run_conversion,
)
from trajbench.converters.scenarionet.drivable import scenario_drivable_area
from trajbench.converters.scenarionet.grids import TIME_GRIDS, sample_grid
from trajbench.converters.scenarionet.lanes import _feature_type, build_lane_inputs, lane_records
from trajbench.converters.scenarionet.scenario import SOURCE, _name, parse_scenario, unique_names
from trajbench.converters.scenarionet.selection import (
    DEFAULT_MIN_DISPLACEMENT,
    SelectionRules,
    scenario_samples,
)
from trajbench.converters.scenarionet.splits import SPLIT_MODES, SPLIT_NAME, assign_splits
from trajbench.converters.scenarionet.unpickler import load_pickle
from trajbench.core.errors import ConfigError, DataError
from trajbench.core.io import check_file_name, check_seed, printable
from trajbench.core.sources import scenarionet_manifest_label

SUMMARY_FILE = "dataset_summary.pkl"
MAPPING_FILE = "dataset_mapping.pkl"


def discover_scenarios(source_dir: Path) -> dict[str, Path]:
    """``{key: path}`` of the scenario pickles of a ScenarioNet folder.

    With ``dataset_summary.pkl`` the scenarios are its keys, found in the sub-folder
    that ``dataset_mapping.pkl`` names (ScenarioNet's merged datasets) or beside it;
    without it, every ``*.pkl`` in the folder except the two summary files.
    """
    source_dir = Path(source_dir)
    if not source_dir.is_dir():
        raise DataError(f"{source_dir}: not a folder (expected a ScenarioNet dataset folder)")
    summary_path = source_dir / SUMMARY_FILE
    if summary_path.is_file():
        summary = load_pickle(summary_path)
        if not isinstance(summary, dict):
            raise DataError(f"{summary_path}: expected a dict keyed by scenario file name")
        mapping: dict[str, Any] = {}
        if (source_dir / MAPPING_FILE).is_file():
            loaded = load_pickle(source_dir / MAPPING_FILE)
            if not isinstance(loaded, dict):
                raise DataError(f"{source_dir / MAPPING_FILE}: expected a dict file name -> folder")
            mapping = loaded
        found = {}
        names = unique_names(summary, str(summary_path), "scenario file name")
        folders = unique_names(mapping, str(source_dir / MAPPING_FILE), "scenario file name")
        for name in sorted(names):
            check_file_name(name, "scenario file name", str(summary_path))
            folder = _relative_folder(
                mapping[folders[name]] if name in folders else "", source_dir / MAPPING_FILE, name
            )
            path = source_dir / folder / name
            if not path.exists() and not path.is_symlink():
                raise DataError(f"{summary_path}: lists scenario {name}, but {path} does not exist")
            found[str(Path(folder) / name) if folder else name] = path
    else:
        found = {
            p.name: p
            for p in sorted(source_dir.glob("*.pkl"))
            if p.name not in (SUMMARY_FILE, MAPPING_FILE)
        }
    if not found:
        raise DataError(f"{source_dir}: no ScenarioNet scenario pickles (*.pkl) found")
    return found


def _relative_folder(value: Any, where: Path, name: str) -> str:
    """A ``dataset_mapping.pkl`` folder: text, relative, each part a plain name (no ``..``)."""
    folder = _name(value, f"{where}: folder of {printable(name)}")
    parts = [part for part in folder.split("/") if part not in ("", ".")]
    if folder.startswith("/") or "\\" in folder:
        raise DataError(
            f"{where}: folder {printable(repr(folder))} of {printable(name)} must be relative "
            "to the dataset folder"
        )
    for part in parts:
        check_file_name(part, f"folder of {printable(name)}", str(where))
    return "/".join(parts)


@dataclass
class _ScenarioInfo:
    key: str
    scene_name: str
    dataset: str
    version: str
    location: str
    drivable: shapely.Geometry
    drivable_method: str
    dropped_agent_types: Counter[str]
    map_feature_types: Counter[str]
    connectivity: str
    synthetic: bool


def _survey(key: str, path: Path, config: ConvertConfig) -> _ScenarioInfo:
    where = str(path)
    scenario = parse_scenario(load_pickle(path), key, where)
    lanes = lane_records(scenario.map_features, config.lane_resolution, where)
    _, connectivity = build_lane_inputs(lanes) if lanes else ([], "none")
    drivable, method = scenario_drivable_area(scenario.map_features, lanes, where)
    return _ScenarioInfo(
        key=key,
        scene_name=scenario.scene_name,
        dataset=scenario.dataset,
        version=scenario.version,
        location=scenario.location,
        drivable=drivable,
        drivable_method=method,
        dropped_agent_types=Counter(
            t.raw_type for t in scenario.tracks.values() if t.agent_type is None
        ),
        map_feature_types=Counter(_feature_type(r) for r in scenario.map_features.values()),
        connectivity=connectivity,
        synthetic=scenario.synthetic,
    )


def convert_scenarionet(
    source_dir: Path,
    out: Path,
    config: ConvertConfig,
    split_mode: str = "auto",
    val_fraction: float = 0.25,
    split_seed: int = 0,
    min_displacement: float = DEFAULT_MIN_DISPLACEMENT,
    select_fraction: float = 0.0,
    progress: bool = True,
    include_sdc: bool = False,
    splits: Sequence[str] = ("all",),
    time_grid: str = "nuscenes",
) -> dict[str, Any]:
    """Convert a ScenarioNet folder to trajbench shards under ``out``; returns the manifest.

    One shard job per group of ``config.scenes_per_shard`` scenario files of a split;
    resumable and atomic through :func:`run_conversion`. See the module docstring for
    the selection, map and split rules. ``splits`` limits which of the resulting splits
    are written (``all``: every one). ``time_grid``: ``nuscenes`` (2 Hz keyframes, 5 +
    12) or ``native`` (the source's 10 Hz and lengths, by dataset:
    :mod:`trajbench.converters.scenarionet.grids`). Prints the scenes per split when ``progress``.
    """
    source_dir, out = Path(source_dir), Path(out)
    rules = SelectionRules(min_displacement=min_displacement, include_sdc=include_sdc)
    check_seed(split_seed, "--split-seed")
    if time_grid not in TIME_GRIDS:
        raise ConfigError(f"--time-grid must be one of {TIME_GRIDS}, got {time_grid!r}")
    if split_mode not in SPLIT_MODES:
        raise ConfigError(f"split mode must be one of {SPLIT_MODES}, got {split_mode!r}")
    single_split = None
    if split_mode == "single":
        named = [s for s in splits if s != "all"]
        if len(named) != 1 or len(list(splits)) != 1:
            raise ConfigError(
                "split mode 'single' puts every scene in one split: name it with one --split NAME "
                f"(e.g. --split test), got {list(splits)}"
            )
        single_split = named[0]
        if not SPLIT_NAME.fullmatch(single_split):
            raise ConfigError(
                f"split name {single_split!r}: use letters, digits, '_', '-' and '.' (at most 64)"
            )
    files = discover_scenarios(source_dir)
    console = Console(stderr=True, quiet=not progress)

    infos: list[_ScenarioInfo] = []
    columns = [TextColumn("[bold]read"), BarColumn(), MofNCompleteColumn(), TextColumn("scenarios")]
    with Progress(*columns, disable=not progress, transient=True) as bar:
        task = bar.add_task("read", total=len(files))
        for key, path in files.items():
            infos.append(_survey(key, path, config))
            bar.advance(task)
    by_scene: dict[str, list[str]] = {}
    for info in infos:
        by_scene.setdefault(info.scene_name, []).append(info.key)
    duplicated = {scene: keys for scene, keys in by_scene.items() if len(keys) > 1}
    if duplicated:
        scene, keys = next(iter(duplicated.items()))
        raise DataError(
            f"{source_dir}: scenario {scene} appears in several files ({keys}); each scene must be "
            "one file (ScenarioNet's prediction-mode exports, one file per sample, are not supported)"
        )

    sampling = sample_grid(time_grid, [(str(files[i.key]), i.dataset) for i in infos])
    versions = sorted({info.version for info in infos})
    datasets = sorted({info.dataset for info in infos})
    split_of_scene, split_info = assign_splits(
        [info.scene_name for info in infos],
        versions,
        split_mode,
        val_fraction,
        split_seed,
        select_fraction,
        single_split,
    )
    files_by_split: dict[str, list[str]] = {}
    for info in infos:
        files_by_split.setdefault(split_of_scene[info.scene_name], []).append(info.key)
    counts = {split: len(keys) for split, keys in sorted(files_by_split.items())}
    console.print(
        f"scenarionet: {len(infos)} scenes -> "
        + ", ".join(f"{split} {n}" for split, n in counts.items())
        + f" ({split_info['mode']}, split mode {split_mode!r})",
        markup=False,
    )
    if len(counts) == 1 and split_mode != "single":
        console.print(
            Text.assemble(
                ("note:", "yellow"),
                f" every scene falls in '{next(iter(counts))}'. For a train/val split of these "
                "scenes use split mode 'seeded' (--split-mode seeded --val-fraction F --split-seed S).",
            )
        )
    if "all" not in splits:
        unknown = [s for s in splits if s not in files_by_split]
        if unknown:
            raise ConfigError(
                f"split(s) {unknown} not produced by this conversion: its scenes fall in "
                f"{sorted(files_by_split)} ({split_info['mode']}); choose among those, 'all', "
                "or another split mode"
            )
        files_by_split = {s: keys for s, keys in files_by_split.items() if s in splits}
        console.print(f"scenarionet: writing only {sorted(files_by_split)}", markup=False)

    source_label = f"ScenarioNet {'+'.join(datasets)} ({source_dir})"

    def extract(job: ShardJob) -> list[dict[str, Any]]:
        rows: list[dict[str, Any]] = []
        for key in job.scenes:
            path = files[key]
            scenario = parse_scenario(load_pickle(path), key, str(path))
            rows.extend(scenario_samples(scenario, job.split, config, rules, str(path), sampling))
        return rows

    extra_files = [
        source_dir / name for name in (SUMMARY_FILE, MAPPING_FILE) if (source_dir / name).is_file()
    ]
    content = fingerprint_files([*files.values(), *extra_files], source_dir)
    selection = rules.to_json()
    options = {"selection": selection, "split": {**split_info, "scenes": split_of_scene}}
    if sampling.name != "nuscenes":  # the nuScenes grid keeps its fingerprint and manifest
        selection = {**selection, **sampling.to_json()}
        for key in ("keyframe_every_steps", "past_keyframes", "future_keyframes_required"):
            selection.pop(key)
        options["selection"] = selection
    fingerprint = options_fingerprint(content, options)

    dropped: Counter[str] = Counter()
    feature_types: Counter[str] = Counter()
    for info in infos:
        dropped.update(info.dropped_agent_types)
        feature_types.update(info.map_feature_types)
    locations = sorted({info.location for info in infos})
    drivable_methods = {
        location: sorted({i.drivable_method for i in infos if i.location == location})
        for location in locations
    }
    connectivity = sorted({info.connectivity for info in infos})
    drivable = {}
    for location in locations:
        parts = [
            info.drivable
            for info in infos
            if info.location == location and not info.drivable.is_empty
        ]
        drivable[location] = shapely.union_all(parts) if parts else shapely.MultiPolygon()
    manifest = run_conversion(
        out=out,
        source=SOURCE,
        source_label=source_label,
        jobs=plan_shards(files_by_split, config.scenes_per_shard),
        extract=extract,
        config=config,
        fingerprint=fingerprint,
        extra_manifest={
            "data_source": scenarionet_manifest_label(
                datasets, versions, any(info.synthetic for info in infos)
            ),
            "scenarionet": {
                "datasets": datasets,
                "versions": versions,
                "scenarios": len(infos),
                "scenes_per_split": {
                    split: len(keys) for split, keys in sorted(files_by_split.items())
                },
                "dropped_agent_types": dict(sorted(dropped.items())),
                "map_feature_types": dict(sorted(feature_types.items())),
                "lane_predecessors": connectivity,
                "drivable_area_methods": drivable_methods,
            },
            "selection": selection,
            "split": {**split_info, "scenes": dict(sorted(split_of_scene.items()))},
            "locations": locations,
        },
        progress=progress,
        drivable_areas=drivable,
        time_grid=sampling.grid,
    )
    samples = {split: entry["samples"] for split, entry in manifest["splits"].items()}
    console.print(f"scenarionet: wrote {samples} samples to {out}", markup=False)
    return manifest


def options_fingerprint(content: str, options: Mapping[str, Any]) -> str:
    """sha256 of the source files' fingerprint and the conversion options.

    The options (selection rules, split) are part of it, so converting again into the
    same folder with other options is refused instead of mixing two datasets.
    """
    digest = hashlib.sha256(content.encode())
    digest.update(json.dumps(options, sort_keys=True).encode())
    return digest.hexdigest()


class ScenarioNetConverter:
    """The :class:`~trajbench.converters.common.protocol.Converter` of ScenarioNet folders
    (:func:`convert_scenarionet`); ``version`` is not used (the pickles carry theirs)."""

    name = "scenarionet"
    option_names: tuple[str, ...] = (
        "split_mode", "val_fraction", "split_seed", "select_fraction", "min_displacement",
        "include_sdc", "time_grid",
    )  # fmt: skip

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
        return convert_scenarionet(
            source, out, splits=splits, config=config, progress=progress, **dict(options)
        )


CONVERTER = ScenarioNetConverter()
