"""Converting a nuScenes dataroot: read and check everything, then write the shards.

Manifest
--------
Besides the core's fields: ``data_source`` ("synthetic nuScenes-format dataroot" when
the dataroot holds the generator's ``SYNTHETIC.json``, else "nuScenes <version>"),
``nuscenes_version``, ``locations``, scenes per split and the category rule. The source
fingerprint covers the six tables read, the split file and the map file of every
location the version's logs name (not just this run's), so splits converted one at a
time into one folder agree.

Overlap
-------
With ``config.workers > 1`` the fixed costs run side by side on the cores: one forked
process parses the map files of the locations ``log.json`` names (largest first)
while this process parses the metadata tables, and a thread hashes the source files
for the fingerprint while the splits and chains are resolved. The results are taken,
and their errors raised, at the point where the serial run reaches them, so a bad
input fails with the same message; a map that no used scene needs is never waited for.
"""

from __future__ import annotations

import json
import multiprocessing
import multiprocessing.process
import pickle
import threading
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from trajbench import schema
from trajbench.converters.common import (
    ConvertConfig,
    LaneMap,
    fingerprint_files,
    plan_shards,
    run_conversion,
)
from trajbench.converters.common.collector import collector_paused
from trajbench.converters.nuscenes.chains import FUTURE_SECONDS, follow_chain, history_indices
from trajbench.converters.nuscenes.extraction import SOURCE, _check_finite, _Extraction
from trajbench.converters.nuscenes.split_plan import (
    PREDICTION_FILE,
    AnnotationLookup,
    plan_split,
    read_prediction_file,
    resolve_splits,
)
from trajbench.converters.nuscenes.tables import read_tables
from trajbench.converters.nuscenes_map import LocationMap, load_location_map, map_path
from trajbench.core.errors import DataError
from trajbench.core.io import is_file_name
from trajbench.core.sources import SYNTHETIC_MARKER, nuscenes_manifest_label
from trajbench.schema.manifest import Manifest


def data_source_of(dataroot: Path, version: str) -> str:
    """``synthetic nuScenes-format dataroot`` for a `trajbench synth` dataroot, else ``nuScenes <version>``."""
    return nuscenes_manifest_label(version, (Path(dataroot) / SYNTHETIC_MARKER).is_file())


class MapPreload:
    """Map files parsed in one forked process while the caller parses the tables.

    :meth:`start` reads ``log.json`` (a few kB) for the locations and starts one forked
    process that runs :func:`~trajbench.converters.nuscenes_map.load_location_map` for
    each location whose map file exists, largest file first, and sends each result (or
    the load's error) through a pipe of its own. Nothing is checked here: when ``log.json``
    does not read, nothing is started and the table reader reports it. :meth:`take`
    returns the maps of the given locations, raising a load's own error (the one the
    serial load gives); a location that was not started is loaded in this process. A
    thread receives the results as they come.
    :meth:`close` kills the process, at once, whatever it is doing: the pipe is private to
    the two processes, so no lock that another process needs can be left held (a
    ``multiprocessing.Pool`` killed while its worker sends a result leaves the result
    queue's lock held, and its own shutdown then waits for that lock for ever).
    """

    def __init__(
        self,
        dataroot: Path,
        resolution: float,
        process: multiprocessing.process.BaseProcess | None,
        reader: Connection | None,
        started: Sequence[str],
    ) -> None:
        self.dataroot, self.resolution = Path(dataroot), resolution
        self.process, self.reader, self.started = process, reader, list(started)
        self.arrived: dict[str, tuple[bool, Any]] = {}
        self.ended = False  # the pipe reached its end: nothing more will arrive
        self.ready = threading.Condition()
        # results are received as they come, so the child goes on to the next map while
        # the caller is still reading the tables
        self.receiver: threading.Thread | None = None
        if reader is not None:
            self.receiver = threading.Thread(target=self._receive, daemon=True)
            self.receiver.start()

    def _receive(self) -> None:
        assert self.reader is not None
        try:
            while True:
                name, ok, value = self.reader.recv()
                with self.ready:
                    self.arrived[name] = (ok, value)
                    self.ready.notify_all()
        except (EOFError, OSError):
            with self.ready:
                self.ended = True
                self.ready.notify_all()

    @classmethod
    def start(cls, dataroot: Path, version: str, resolution: float) -> MapPreload:
        try:
            logs = json.loads((Path(dataroot) / version / "log.json").read_text(encoding="utf-8"))
            named = {
                r["location"]
                for r in logs
                if isinstance(r.get("location"), str) and is_file_name(r["location"])
            }  # the table reader reports a location that cannot name a file
            files = {loc: map_path(dataroot, loc) for loc in named}
            sizes = {loc: path.stat().st_size for loc, path in files.items() if path.is_file()}
        except (OSError, ValueError, TypeError, AttributeError):
            return cls(dataroot, resolution, None, None, [])
        if not sizes:
            return cls(dataroot, resolution, None, None, [])
        order = sorted(sizes, key=lambda loc: (-sizes[loc], loc))
        context = multiprocessing.get_context("fork")
        reader, writer = context.Pipe(duplex=False)
        process = context.Process(
            target=_load_maps, args=(writer, Path(dataroot), order, resolution), daemon=True
        )
        process.start()
        writer.close()  # the child's end: EOF here once the child has gone
        return cls(dataroot, resolution, process, reader, order)

    def take(self, locations: Sequence[str]) -> list[LocationMap]:
        out = []
        for location in locations:
            if location not in self.started:
                out.append(_load_location_map(self.dataroot, location, self.resolution))
                continue
            with self.ready:
                while location not in self.arrived and not self.ended:
                    self.ready.wait()
            if location not in self.arrived:
                assert self.process is not None
                self.process.join()
                raise RuntimeError(
                    f"the process loading the map files of {self.dataroot} ended (exit "
                    f"code {self.process.exitcode}) before the map of {location} arrived"
                )
            ok, value = self.arrived[location]
            if not ok:
                raise value
            out.append(value)
        return out

    def close(self) -> None:
        """Stop the process (and any load still running that nothing took)."""
        if self.process is not None:
            self.process.kill()
            self.process.join()
            self.process = None
        if self.receiver is not None:
            self.receiver.join()  # the child's end is closed: the receiver reads EOF
            self.receiver = None
        if self.reader is not None:
            self.reader.close()
            self.reader = None


def _load_maps(writer: Connection, dataroot: Path, order: Sequence[str], resolution: float) -> None:
    """The preload process: each location's map, or the error its load raised, in turn."""
    for location in order:
        result: tuple[str, bool, Any]
        try:
            result = (location, True, _load_location_map(dataroot, location, resolution))
        except Exception as error:  # sent to the caller, which raises it where it is taken
            result = (location, False, _portable(error, location))
        writer.send(result)
    writer.close()


def _portable(error: Exception, location: str) -> Exception:
    """``error`` if it survives pickling both ways, else a RuntimeError with its text: the
    caller's receiving thread must be able to read every message (one it cannot unpickle
    would end the thread and leave :meth:`MapPreload.take` waiting)."""
    try:
        pickle.loads(pickle.dumps(error))
    except Exception:
        return RuntimeError(f"loading the map of {location}: {error!r}")
    return error


def _load_location_map(dataroot: Path, location: str, resolution: float) -> LocationMap:
    """:func:`~trajbench.converters.nuscenes_map.load_location_map` with the cyclic
    collector paused (:mod:`trajbench.converters.common.collector`): the parse and the
    map building allocate millions of containers and free none in cycles."""
    with collector_paused():
        return load_location_map(dataroot, location, resolution)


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
    written by :func:`trajbench.converters.common.run_conversion` (parallel over scene groups with
    ``config.workers``, resumable, atomic). Returns the manifest.
    """
    config = config or ConvertConfig()
    say = log or (lambda message: None)
    dataroot = Path(dataroot)
    chosen = resolve_splits(splits, version)
    if not dataroot.is_dir():
        raise DataError(f"{dataroot}: dataroot not found")

    say(f"reading {dataroot / version}")
    overlap = config.workers > 1
    preload = MapPreload.start(dataroot, version, config.lane_resolution) if overlap else None
    hashing = ThreadPoolExecutor(1) if overlap else None
    try:
        return _convert(dataroot, out, version, chosen, config, progress, say, preload, hashing)
    finally:
        if preload is not None:
            preload.close()
        if hashing is not None:
            hashing.shutdown(wait=True)


def _convert(
    dataroot: Path,
    out: Path,
    version: str,
    chosen: Sequence[str],
    config: ConvertConfig,
    progress: bool,
    say: Callable[[str], None],
    preload: MapPreload | None,
    hashing: ThreadPoolExecutor | None,
) -> dict[str, Any]:
    """:func:`convert_nuscenes` after the argument checks; ``preload`` / ``hashing`` (both
    or neither) run the map loads and the fingerprint beside this process's work."""
    with collector_paused():  # millions of JSON records, no reference cycles
        tables = read_tables(dataroot, version)
        prediction = read_prediction_file(dataroot)
    prediction_path = dataroot / PREDICTION_FILE
    # every map the version's logs name (not only this run's): one fingerprint for every
    # split, so splits converted one at a time into one folder agree
    named_maps = {map_path(dataroot, location) for location in set(tables.scene_location)}
    fingerprint_paths = [
        *tables.paths,
        prediction_path,
        *sorted(p for p in named_maps if p.is_file()),
    ]
    fingerprint_job: Future[str] | None = None
    if hashing is not None:
        fingerprint_job = hashing.submit(fingerprint_files, fingerprint_paths, dataroot)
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
                f"(named by {tables.table('log')}); download the nuScenes map expansion (v1.3) from "
                "nuscenes.org/nuscenes#download and unzip it into DATAROOT/maps (its expansion/ "
                "folder holds <location>.json)"
            )
    location_maps: dict[str, LocationMap] = {}
    lane_maps: dict[str, LaneMap] = {}
    say(f"maps {', '.join(locations)}")
    if preload is not None:
        # parsed beside the tables, largest first (JSON parsing is most of the cost)
        by_size = sorted(locations, key=lambda loc: (-map_path(dataroot, loc).stat().st_size, loc))
        loaded = preload.take(by_size)
        preload.close()
    else:
        loaded = [
            _load_location_map(dataroot, location, config.lane_resolution) for location in locations
        ]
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
    if fingerprint_job is not None and hashing is not None:
        fingerprint = fingerprint_job.result()
        hashing.shutdown(wait=True)  # no idle thread in the process the shard workers fork from
    else:
        fingerprint = fingerprint_files(fingerprint_paths, dataroot)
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


class NuScenesConverter:
    """The :class:`~trajbench.converters.common.protocol.Converter` of nuScenes dataroots
    (:func:`convert_nuscenes`); it takes no source-specific options."""

    name = "nuscenes"
    option_names: tuple[str, ...] = ()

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
        return convert_nuscenes(
            source, out, version=version, splits=splits, config=config, progress=progress, log=log
        )


CONVERTER = NuScenesConverter()
