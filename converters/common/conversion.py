"""Running a conversion: shards in parallel, resumable and atomic, then the manifest.

:func:`run_conversion` checks what is already in the output folder (pin file, earlier
manifest, every shard's origin), writes the missing shards through the converter's
extractor (in forked workers when ``config.workers > 1``), the drivable areas, and
last the manifest, the commit point.
"""

from __future__ import annotations

import contextlib
import multiprocessing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import shapely
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from trajbench import schema
from trajbench.converters.common.collector import frozen_heap
from trajbench.converters.common.config import ConvertConfig
from trajbench.converters.common.shards import (
    PIN_FILE,
    SHARD_CONFIG_KEY,
    SHARD_FINGERPRINT_KEY,
    SHARD_SOURCE_KEY,
    ShardJob,
    config_text,
    is_own_temporary,
    remove_stale_temporaries,
    shard_origin,
    write_drivable_area,
)
from trajbench.core.errors import ConfigError, DataError, TrajbenchError
from trajbench.core.io import LOCK_FILE, output_lock, printable
from trajbench.core.progress import ProgressLog, is_terminal
from trajbench.schema.manifest import MANIFEST_FILE, Manifest, ShardEntry, SplitCount

# The extractor runs in worker processes; it is set before the pool forks so large
# read-only state (tables, lane maps) is shared copy-on-write instead of pickled.
_EXTRACTOR: Callable[[ShardJob], list[dict[str, Any]]] | None = None
_SHARD_CONTEXT: dict[str, Any] = {}


def _write_job(job: ShardJob) -> tuple[ShardJob, int, str]:
    """Extract and write one shard; returns the job, its row count and the file's sha256
    (hashed here, in the worker, while the file is fresh in the page cache)."""
    assert _EXTRACTOR is not None
    out: Path = _SHARD_CONTEXT["out"]
    rows = _EXTRACTOR(job)
    path = job.path(out)
    _check_unique_ids(rows, f"{_SHARD_CONTEXT['source_label']} ({job.split}, {path.name})")
    count = schema.write_shard(
        rows,
        path,
        lane_segment_points=_SHARD_CONTEXT["lane_segment_points"],
        where=f"{_SHARD_CONTEXT['source_label']} ({job.split}, scenes {job.scenes[0]}..{job.scenes[-1]})",
        grid=_SHARD_CONTEXT["grid"],
        float_type=_SHARD_CONTEXT["float_type"],
        extra_metadata={
            SHARD_SOURCE_KEY: _SHARD_CONTEXT["source"],
            SHARD_FINGERPRINT_KEY: _SHARD_CONTEXT["fingerprint"],
            SHARD_CONFIG_KEY: _SHARD_CONTEXT["config_text"],
        },
    )
    return job, count, schema.file_sha256(path)


def _earlier_entries(manifest: Manifest | None) -> dict[tuple[str, str], ShardEntry]:
    """The shard entries an earlier manifest lists, by (split, file name)."""
    shards = manifest.shards if manifest is not None and manifest.shards is not None else {}
    return {(split, entry.file): entry for split, entries in shards.items() for entry in entries}


def _check_unique_ids(rows: Sequence[Mapping[str, Any]], where: str) -> None:
    """No shard holds one ``sample_id`` twice (a duplicate would be scored twice)."""
    seen: set[Any] = set()
    for row in rows:
        sample_id = row.get("sample_id")
        if sample_id in seen:
            raise DataError(
                f"{where}: sample_id {printable(repr(sample_id))} occurs twice; each sample "
                "must be unique (duplicate sample tokens or object ids in the input?)"
            )
        seen.add(sample_id)


def _holds_conversion(out: Path) -> bool:
    """Whether ``out`` is empty (but for trajbench's lock and temporaries) or holds a conversion."""
    if (out / PIN_FILE).exists() or (out / MANIFEST_FILE).exists():
        return True
    if any(out.glob("*/shard-*.parquet")):
        return True  # shards without a pin: each is checked for its origin
    return all(p.name == LOCK_FILE or is_own_temporary(p) for p in out.iterdir())


def _refuse_foreign(out: Path) -> None:
    raise ConfigError(
        f"--out {printable(out)} is not empty and holds no trajbench conversion (no "
        f"{MANIFEST_FILE}, no {PIN_FILE}); choose an empty or new folder, so that nothing of "
        "yours is overwritten or removed"
    )


def _cleanup_after_failure(
    out: Path, created: bool, pin_written: bool, folders_before: set[Path], written: Sequence[Path]
) -> None:
    """After a failed run: the files this run wrote go when the failure is the input's
    (``written``: shards and maps); after a failed first run also the pin, the folders
    this run made and ``out`` itself. Nothing that was there before is touched."""
    for path in written:
        path.unlink(missing_ok=True)
    if any(out.glob("*/shard-*.parquet")) or (out / MANIFEST_FILE).exists():
        return
    if pin_written:
        (out / PIN_FILE).unlink(missing_ok=True)
    made = [
        p for p in out.iterdir() if p.is_dir() and not p.is_symlink() and p not in folders_before
    ]
    for folder in sorted(made, reverse=True):
        with contextlib.suppress(OSError):
            folder.rmdir()  # only when empty
    if created:
        (out / LOCK_FILE).unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            out.rmdir()


@dataclass(frozen=True)
class ConversionRequest:
    """What one conversion writes: the arguments of :func:`run_conversion`.

    ``out`` the shard folder; ``source`` (the shards' ``source`` column) and
    ``source_label`` (the converter's description of its input, in errors and the
    manifest); ``jobs`` the planned shards and ``extract`` the rows of one; ``config``
    the converter config and ``fingerprint`` the sha256 of the source files (both pinned
    in every shard); ``extra_manifest`` the converter's own manifest fields;
    ``drivable_areas`` location -> geometry for ``maps/``; ``progress`` a progress bar;
    ``time_grid`` the samples' grid (recorded in the manifest and every shard);
    ``float_type`` the type of the shards' float list columns (recorded where it is not
    ``float32``, :mod:`trajbench.schema.precision`).
    """

    out: Path
    source: str
    source_label: str
    jobs: Sequence[ShardJob]
    extract: Callable[[ShardJob], list[dict[str, Any]]]
    config: ConvertConfig
    fingerprint: str
    extra_manifest: Mapping[str, Any] | None = None
    progress: bool = True
    drivable_areas: Mapping[str, shapely.Geometry] | None = None
    time_grid: schema.TimeGrid = schema.NUSCENES_GRID
    float_type: str = schema.DEFAULT_FLOAT_TYPE


def run_conversion(
    *,
    out: Path,
    source: str,
    source_label: str,
    jobs: Sequence[ShardJob],
    extract: Callable[[ShardJob], list[dict[str, Any]]],
    config: ConvertConfig,
    fingerprint: str,
    extra_manifest: Mapping[str, Any] | None = None,
    progress: bool = True,
    drivable_areas: Mapping[str, shapely.Geometry] | None = None,
    time_grid: schema.TimeGrid = schema.NUSCENES_GRID,
    float_type: str = schema.DEFAULT_FLOAT_TYPE,
) -> dict[str, Any]:
    """Write every planned shard (skipping finished ones), the maps, and then the manifest.

    Every shard carries, as Parquet key-value metadata, the source fingerprint and the
    converter config it was made from. Resumable: before anything is written, every
    ``shard-*.parquet`` already in ``out`` is checked; one from another source or with
    other settings (a copied folder, say) is refused, so two datasets never mix. A
    planned shard is skipped only when it is complete (its footer reads, its metadata
    matches and, when an earlier manifest lists it, its sha256 matches); otherwise it is
    written again. Stale ``.tmp`` files of killed runs are removed. The settings are also
    pinned in ``OUT/.trajbench-convert.json``. ``drivable_areas`` (location -> geometry)
    go to ``maps/``; ``manifest.json`` (with rows, bytes and sha256 per shard) is written
    last, as the commit point, and never holds NaN. After a failure on a fresh folder
    nothing is left behind. Returns the manifest. (The arguments are those of
    :class:`ConversionRequest`; :func:`run_request` takes one.)
    """
    return run_request(
        ConversionRequest(
            out=Path(out),
            source=source,
            source_label=source_label,
            jobs=jobs,
            extract=extract,
            config=config,
            fingerprint=fingerprint,
            extra_manifest=extra_manifest,
            progress=progress,
            drivable_areas=drivable_areas,
            time_grid=time_grid,
            float_type=float_type,
        )
    )


def run_request(request: ConversionRequest) -> dict[str, Any]:
    """:func:`run_conversion` of one :class:`ConversionRequest`: the checks of what ``out``
    already holds, then the shards, the maps and the manifest; returns the manifest."""
    out = Path(request.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: the output path exists and is not a folder")
    created = not out.exists()
    if not created and not _holds_conversion(out):
        _refuse_foreign(out)  # before the lock file is made in a folder of someone else's
    try:
        with output_lock(out, "convert"):
            return _run_locked(request, out, created)
    except BaseException:
        if created and out.is_dir() and not any(p.name != LOCK_FILE for p in out.iterdir()):
            (out / LOCK_FILE).unlink(missing_ok=True)
            with contextlib.suppress(OSError):
                out.rmdir()
        raise


def _run_locked(request: ConversionRequest, out: Path, created: bool) -> dict[str, Any]:
    """:func:`run_request` while holding the lock on ``out`` (``created``: made by this run)."""
    global _EXTRACTOR
    source, fingerprint, config = request.source, request.fingerprint, request.config
    cfg_text = config_text(config)
    settings = {
        "source": source,
        "fingerprint": fingerprint,
        "config": config.to_json(),
        "schema_version": schema.SCHEMA_VERSION,
        "time_grid": request.time_grid.to_json(),
    }
    if request.float_type != schema.DEFAULT_FLOAT_TYPE:
        settings["float_type"] = request.float_type
    pin = out / PIN_FILE
    manifest_path = out / MANIFEST_FILE
    mixing = "use a new --out folder or delete this one, so that two datasets never mix"
    if not _holds_conversion(out):
        _refuse_foreign(out)
    if pin.exists():
        previous = schema.read_json(pin, "conversion pin file")
        if previous != settings:
            raise ConfigError(
                f"{out} already holds a conversion with other settings or another source "
                f"(see {pin}); {mixing}"
            )
    earlier = Manifest.read_existing(out)
    if earlier is not None and (
        earlier.fingerprint != fingerprint
        or earlier.source != source
        or earlier.config != config.to_json()
    ):
        raise ConfigError(
            f"{manifest_path} describes a conversion of another source or with other settings "
            f"(fingerprint {str(earlier.fingerprint)[:16]}, this one {fingerprint[:16]}); {mixing}"
        )
    planned = {job.path(out) for job in request.jobs}
    earlier_entries = _earlier_entries(earlier)
    done: dict[Path, str | None] = {}  # complete planned shards -> sha256 when computed
    stale: list[Path] = []
    for path in sorted(out.glob("*/shard-*.parquet")):
        state, why = shard_origin(path, source, fingerprint, cfg_text)
        if state == "foreign":
            raise ConfigError(f"{path} was not made by this conversion ({why}); {mixing}")
        if path not in planned:
            continue  # another split of this same conversion, converted earlier
        if state == "unreadable":
            stale.append(path)
            continue
        entry = earlier_entries.get((path.parent.name, path.name))
        digest = None
        if entry is not None and entry.sha256 is not None:
            digest = schema.file_sha256(path)
            if digest != entry.sha256:
                stale.append(path)
                continue
        done[path] = digest

    folders_before = {p for p in out.iterdir() if p.is_dir()}
    existed = {
        *out.glob("*/shard-*.parquet"),
        *out.glob("maps/*.drivable.wkb"),
    }
    pin_written = False
    try:
        remove_stale_temporaries(out)
        for path in stale:  # a damaged shard under its final name is written again
            path.unlink(missing_ok=True)
        if not pin.exists():
            schema.atomic_write_json(pin, settings, allow_nan=False)
            pin_written = True
        manifest = _convert_and_commit(request, out, cfg_text, earlier, done)
    except BaseException as error:
        # a fault in the input (not a kill) leaves nothing of this run; a kill keeps the
        # finished shards for the resume
        written: list[Path] = []
        if isinstance(error, (TrajbenchError, ValueError)) and not (out / MANIFEST_FILE).exists():
            written = [
                p
                for p in (*out.glob("*/shard-*.parquet"), *out.glob("maps/*.drivable.wkb"))
                if p not in existed
            ]
        _cleanup_after_failure(out, created, pin_written, folders_before, written)
        raise
    finally:
        _EXTRACTOR = None
    return manifest


def _convert_and_commit(
    request: ConversionRequest,
    out: Path,
    cfg_text: str,
    earlier: Manifest | None,
    done: Mapping[Path, str | None],
) -> dict[str, Any]:
    """The writing half of :func:`run_request`: shards, maps, then the manifest.

    ``cfg_text`` is the pinned config text, ``earlier`` the manifest of an earlier run,
    ``done`` the complete planned shards (-> sha256 when computed), which are kept."""
    global _EXTRACTOR
    jobs, config, source_label = request.jobs, request.config, request.source_label
    todo = [job for job in jobs if job.path(out) not in done]
    _EXTRACTOR = request.extract
    _SHARD_CONTEXT.update(
        out=out,
        lane_segment_points=config.lane_segment_points,
        source=request.source,
        source_label=source_label,
        fingerprint=request.fingerprint,
        config_text=cfg_text,
        grid=request.time_grid,
        float_type=request.float_type,
    )
    columns = [
        TextColumn("[bold]convert"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("shards"),
        TimeRemainingColumn(),
    ]
    digests: dict[Path, str | None] = dict(done)  # shard -> sha256 (None: not computed yet)
    terminal = is_terminal()  # a log file gets one line per shard instead of the bar
    log = ProgressLog(
        "convert", len(jobs), "shards",
        enabled=request.progress and not terminal, done=len(jobs) - len(todo),
    )  # fmt: skip
    log.line(f"start, {len(todo)} shards to write into {out}", done=len(jobs) - len(todo))

    def shard_done(job: Any) -> None:
        bar.advance(task)
        log.line(f"{job.split}/{job.path(out).name}, {len(job.scenes)} scenes", done=len(digests))

    # the extraction state (tables, lane maps) in the collector's permanent generation
    # while the shards are written (trajbench.converters.common.collector)
    with (
        frozen_heap(),
        Progress(*columns, disable=not (request.progress and terminal), transient=False) as bar,
    ):
        task = bar.add_task("convert", total=len(jobs), completed=len(jobs) - len(todo))
        if config.workers > 1 and len(todo) > 1:
            context = multiprocessing.get_context("fork")
            # the shards with most scenes first, so that no long one is left for the end
            # while the other workers idle (the shards do not depend on the order)
            ordered = sorted(todo, key=lambda job: -len(job.scenes))
            with context.Pool(min(config.workers, len(todo))) as pool:
                for job, _, digest in pool.imap_unordered(_write_job, ordered):
                    digests[job.path(out)] = digest
                    shard_done(job)
        else:
            for job in todo:
                _, _, digests[job.path(out)] = _write_job(job)
                shard_done(job)

    counts: dict[str, int] = {}
    records: dict[str, list[dict[str, Any]]] = {}
    for job in jobs:
        record = schema.shard_record(job.path(out), digests.get(job.path(out)))
        counts[job.split] = counts.get(job.split, 0) + int(record["rows"])
        records.setdefault(job.split, []).append(record)
    empty = [split for split, n in counts.items() if n == 0]
    if empty:
        for job in jobs:
            if job.split in empty:
                job.path(out).unlink(missing_ok=True)
        raise DataError(f"{source_label}: the conversion produced no samples for split(s) {empty}")
    for location, geometry in sorted((request.drivable_areas or {}).items()):
        write_drivable_area(out, location, geometry)
    # the manifest writer: the earlier run's splits stay listed, this run's replace theirs
    base = earlier if earlier is not None else Manifest()
    splits = dict(base.splits or {})
    shards = dict(base.shards or {})
    for split in counts:
        splits[split] = SplitCount(samples=counts[split], shards=len(records[split]))
        shards[split] = tuple(
            ShardEntry.from_json(r, str(out / MANIFEST_FILE), split)
            for r in sorted(records[split], key=lambda r: str(r["file"]))
        )
    manifest = replace(
        base,
        schema_version=schema.SCHEMA_VERSION,
        source=request.source,
        source_label=source_label,
        fingerprint=request.fingerprint,
        config=config.to_json(),
        splits=dict(sorted(splits.items())),
        shards=dict(sorted(shards.items())),
        history_steps=request.time_grid.history_steps,
        future_steps=request.time_grid.future_steps,
        sample_rate_hz=request.time_grid.rate_hz,
        time_grid=request.time_grid,
        float_type=None if request.float_type == schema.DEFAULT_FLOAT_TYPE else request.float_type,
        lane_segment_points=config.lane_segment_points,
    ).with_fields(request.extra_manifest or {}, out / MANIFEST_FILE)
    manifest.write(out)
    return manifest.to_json()
