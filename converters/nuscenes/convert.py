"""Converting a nuScenes dataroot: read and check everything, then write the shards.

Manifest
--------
Besides the core's fields: ``data_source`` ("synthetic nuScenes-format dataroot" when
the dataroot holds the generator's ``SYNTHETIC.json``, else "nuScenes <version>"),
``nuscenes_version``, ``locations``, scenes per split and the category rule. The source
fingerprint covers the six tables read, the split file and the map file of every
location the version's logs name (not just this run's), so splits converted one at a
time into one folder agree.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from converters.common import (
    ConvertConfig,
    LaneMap,
    fingerprint_files,
    plan_shards,
    run_conversion,
)
from converters.nuscenes.chains import FUTURE_SECONDS, follow_chain, history_indices
from converters.nuscenes.extraction import SOURCE, _check_finite, _Extraction
from converters.nuscenes.split_plan import (
    PREDICTION_FILE,
    AnnotationLookup,
    plan_split,
    read_prediction_file,
    resolve_splits,
)
from converters.nuscenes.tables import read_tables
from converters.nuscenes_map import LocationMap, load_location_map, map_path
from trajbench import schema
from trajbench.errors import DataError
from trajbench.manifest import Manifest
from trajbench.sources import SYNTHETIC_MARKER, nuscenes_manifest_label


def data_source_of(dataroot: Path, version: str) -> str:
    """``synthetic nuScenes-format dataroot`` for a `trajbench synth` dataroot, else ``nuScenes <version>``."""
    return nuscenes_manifest_label(version, (Path(dataroot) / SYNTHETIC_MARKER).is_file())


def convert_nuscenes(
    dataroot: Path,
    out: Path,
    *,
    version: str = "v1.0-trainval",
    splits: Sequence[str] = ("all",),
    config: ConvertConfig | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Convert the prediction splits of a nuScenes dataroot to shards under ``out``.

    Everything is read and validated before the first shard is written; shards are
    written by :func:`converters.common.run_conversion` (parallel over scene groups with
    ``config.workers``, resumable, atomic). Returns the manifest.
    """
    config = config or ConvertConfig()
    say = log or (lambda message: None)
    dataroot = Path(dataroot)
    chosen = resolve_splits(splits, version)
    if not dataroot.is_dir():
        raise DataError(f"{dataroot}: dataroot not found")

    say(f"reading {dataroot / version}")
    tables = read_tables(dataroot, version)
    prediction_path = dataroot / PREDICTION_FILE
    prediction = read_prediction_file(dataroot)
    lookup = AnnotationLookup(tables)
    plans = {
        split: plan_split(split, version, tables, lookup, prediction, prediction_path)
        for split in chosen
    }
    del lookup
    for split, plan in plans.items():
        if plan.count == 0:
            raise DataError(
                f"{prediction_path}: split {split!r} has no entries for the scenes of {dataroot / version}"
            )

    # chains: the past of every agent annotation in the used samples, the future of targets
    used_scenes = sorted({tables.scene_index[s] for plan in plans.values() for s in plan.entries})
    ann_scene = tables.sample_scene[tables.ann_sample]
    ann_type = tables.instance_type[tables.ann_instance]
    in_use = np.isin(ann_scene, used_scenes) & (ann_type >= 0)
    used = np.flatnonzero(in_use)
    record_time = tables.sample_time[tables.ann_sample]
    history = np.full((len(tables.ann_token), schema.HISTORY_STEPS), -1, dtype=np.int64)
    history[used] = history_indices(used, tables, record_time)
    futures: dict[str, dict[str, np.ndarray]] = {}
    chain_members = [history[used].reshape(-1)]
    for split, plan in plans.items():
        futures[split] = {}
        for scene_name, (_, anns) in plan.entries.items():
            future = follow_chain(anns, tables.ann_next, record_time, FUTURE_SECONDS)
            futures[split][scene_name] = future
            chain_members.append(future.reshape(-1))
    members = np.unique(np.concatenate(chain_members))
    _check_finite(tables, members[members >= 0])

    # maps: one LaneMap per location, built here so the workers share it
    locations = sorted({tables.scene_location[s] for s in used_scenes})
    for location in locations:
        if not map_path(dataroot, location).is_file():
            raise DataError(
                f"{map_path(dataroot, location)}: map expansion file of location {location!r} not found "
                f"(named by {tables.table('log')})"
            )
    location_maps: dict[str, LocationMap] = {}
    lane_maps: dict[str, LaneMap] = {}
    say(f"maps {', '.join(locations)}")
    map_jobs = [(dataroot, location, config.lane_resolution) for location in locations]
    if config.workers > 1 and len(locations) > 1:
        # parse the map files in parallel, largest first (JSON parsing is most of the cost)
        import multiprocessing

        map_jobs.sort(key=lambda job: -map_path(job[0], job[1]).stat().st_size)
        with multiprocessing.get_context("fork").Pool(min(config.workers, len(map_jobs))) as pool:
            loaded = pool.starmap(load_location_map, map_jobs, chunksize=1)
    else:
        loaded = [load_location_map(*job) for job in map_jobs]
    loaded_by_location = {location_map.location: location_map for location_map in loaded}
    for location in locations:
        location_maps[location] = loaded_by_location[location]
        lane_maps[location] = LaneMap.build(
            location_maps[location].lanes, config.lane_segment_points
        )
        location_maps[location].lanes = []  # the lane map holds what is needed

    order = np.argsort(tables.ann_sample, kind="stable")
    bounds = np.searchsorted(tables.ann_sample[order], np.arange(len(tables.sample_token) + 1))
    source_label = f"nuScenes {version} at {dataroot}"
    state = _Extraction(
        tables=tables,
        plans=plans,
        lane_maps=lane_maps,
        history=history,
        ann_type=ann_type,
        sample_anns=order,
        sample_bounds=bounds,
        futures=futures,
        config=config,
        source_label=source_label,
    )
    jobs = plan_shards(
        {split: list(plan.entries) for split, plan in plans.items()}, config.scenes_per_shard
    )
    # every map the version's logs name (not only this run's): one fingerprint for every
    # split, so splits converted one at a time into one folder agree
    named_maps = {map_path(dataroot, location) for location in set(tables.scene_location)}
    fingerprint = fingerprint_files(
        [*tables.paths, prediction_path, *sorted(p for p in named_maps if p.is_file())], dataroot
    )
    # splits converted into this folder by an earlier run (same settings) stay listed
    earlier = Manifest.read_existing(out)
    earlier_fields = earlier.extra if earlier is not None else {}
    earlier_locations = earlier.locations if earlier is not None and earlier.locations else ()
    outside = {
        split: plan.scenes_outside_version
        for split, plan in plans.items()
        if plan.scenes_outside_version
    }
    extra = {
        "data_source": data_source_of(dataroot, version),
        "nuscenes_version": version,
        "category_map": "vehicle.bicycle/motorcycle -> cyclist, vehicle.* -> vehicle, "
        "human.pedestrian.* -> pedestrian, others dropped",
        "locations": sorted(set(earlier_locations) | set(locations)),
        "scenes": {
            **earlier_fields.get("scenes", {}),
            **{split: len(plan.entries) for split, plan in plans.items()},
        },
        "scenes_outside_version": {
            **{
                k: v
                for k, v in earlier_fields.get("scenes_outside_version", {}).items()
                if k not in plans
            },
            **outside,
        },
    }
    for split, count in outside.items():
        say(f"note: {count} scenes of split {split} are not part of {version} and were left out")
    say(f"{sum(p.count for p in plans.values())} samples in {len(jobs)} shards")
    manifest = run_conversion(
        out=Path(out),
        source=SOURCE,
        source_label=source_label,
        jobs=jobs,
        extract=state.extract,
        config=config,
        fingerprint=fingerprint,
        extra_manifest=extra,
        progress=progress,
        drivable_areas={
            location: location_map.drivable_area for location, location_map in location_maps.items()
        },
    )
    return manifest
