"""Shard files of sample schema v2.0 (v1.0 read too): writing, the manifest, checked reading, verification.

A shard is one zstd Parquet file ``<root>/<split>/shard-NNNNN.parquet`` written
atomically by :func:`write_shard`; ``<root>/manifest.json`` (the commit point of a
conversion) lists every shard with its rows, bytes and sha256. Every reader goes
through :func:`read_split_columns` / :func:`open_shard`, which refuse with a one-line
:class:`~trajbench.core.errors.DataError` naming the file: a shard missing from or not listed
in the manifest, a size or footer row count that differs from it, an unreadable
(truncated, empty, foreign) Parquet file, a wrong schema version or missing columns, a
total that differs from ``splits[split].samples``, and NaN / infinite coordinates
(:func:`check_finite`). :func:`verify_split` (``trajbench inspect --verify``) also
recomputes every sha256.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from trajbench.core.errors import DataError
from trajbench.core.io import atomic_path, file_sha256
from trajbench.schema.columns import COLUMNS, DICTIONARY_COLUMNS, FLOAT_COLUMNS, schema_with
from trajbench.schema.constants import READABLE_SCHEMA_VERSIONS
from trajbench.schema.grid import NUSCENES_GRID, TimeGrid
from trajbench.schema.manifest import MANIFEST_FILE, Manifest, ShardEntry
from trajbench.schema.optional import OPTIONAL_COLUMNS, OPTIONAL_FLOAT_COLUMNS
from trajbench.schema.precision import DEFAULT_FLOAT_TYPE, float_type_of_metadata
from trajbench.schema.rows import file_metadata
from trajbench.schema.tables import checked_table


def write_shard(
    rows: Sequence[Mapping[str, Any]],
    path: Path,
    lane_segment_points: int,
    where: str = "",
    extra_metadata: Mapping[str, str] | None = None,
    grid: TimeGrid = NUSCENES_GRID,
    float_type: str = DEFAULT_FLOAT_TYPE,
) -> int:
    """Validate ``rows`` (lengths of ``grid``) and write them as one zstd Parquet shard,
    atomically, the float list columns as ``float_type``
    (:mod:`trajbench.schema.precision`); the file metadata records the grid and the
    float type.

    The shard appears under its final name only once it is complete: it is written
    to a hidden temporary file in the same directory and renamed. Returns the row count.
    """
    # validate_row of every row, checked column by column (validate_rows), then
    # rows_to_table, from one flattening of the columns
    table = checked_table(rows, lane_segment_points, where or str(path), grid, float_type)
    table = table.replace_schema_metadata(
        file_metadata(lane_segment_points, extra_metadata, grid, float_type)
    )
    # dictionary-encode only the (repetitive) string columns: numeric lists gain
    # nothing from it and it doubles the write time
    try:
        with atomic_path(path) as tmp:
            pq.write_table(table, tmp, compression="zstd", use_dictionary=DICTIONARY_COLUMNS)
    except OSError as error:  # pyarrow's messages do not name the file
        raise OSError(
            error.errno, f"cannot write the shard ({error.strerror or error})", str(path)
        ) from None
    return int(table.num_rows)


def shard_paths(root: Path, split: str) -> list[Path]:
    """The finished shards of one split (temporary files are never listed)."""
    folder = Path(root) / split
    if not folder.is_dir():
        raise DataError(f"{root}: no split '{split}' (expected folder {folder})")
    return sorted(p for p in folder.glob("shard-*.parquet"))


def shard_record(path: Path, sha256: str | None = None) -> dict[str, Any]:
    """What the manifest stores per shard: file name, rows, bytes and sha256."""
    path = Path(path)
    return {
        "file": path.name,
        "rows": open_shard(path).metadata.num_rows,
        "bytes": path.stat().st_size,
        "sha256": sha256 or file_sha256(path),
    }


def open_shard(path: Path, expected: ShardEntry | None = None) -> pq.ParquetFile:
    """Open a shard's footer and check it; every problem is a one-line DataError naming it.

    Checked: the file is Parquet (not truncated), written by trajbench with this schema
    version and with every schema column; and, given its manifest entry ``expected``
    (``rows``, ``bytes``, each when recorded), that its size and footer row count still
    match (a cheap check against truncation and replacement; the full sha256 is checked
    by :func:`verify_split`).
    """
    path = Path(path)
    if expected is not None and expected.bytes is not None:
        size = path.stat().st_size
        if size != expected.bytes:
            raise DataError(
                f"{path}: {size} bytes, the manifest says {expected.bytes}; the shard was "
                "truncated or replaced after conversion (convert again)"
            )
    try:
        handle = pq.ParquetFile(path)
    except (pa.ArrowException, OSError, ValueError) as error:
        raise DataError(
            f"{path}: not a readable Parquet shard, truncated or not written by trajbench "
            f"({type(error).__name__}: {error})"
        ) from None
    meta = handle.schema_arrow.metadata or {}
    version = meta.get(b"trajbench.schema_version", b"?").decode(errors="replace")
    if version not in READABLE_SCHEMA_VERSIONS:
        raise DataError(
            f"{path}: schema version {version!r}, expected one of {list(READABLE_SCHEMA_VERSIONS)}"
        )
    names = set(handle.schema_arrow.names)
    missing = [c for c in COLUMNS if c not in names]
    if missing:
        raise DataError(f"{path}: not a trajbench shard: missing columns {missing}")
    if (
        expected is not None
        and expected.rows is not None
        and handle.metadata.num_rows != expected.rows
    ):
        raise DataError(
            f"{path}: {handle.metadata.num_rows} rows, the manifest says {expected.rows}"
        )
    return handle


def _manifest_count(manifest: Manifest | None, split: str, key: str) -> int | None:
    """``splits[split].samples`` / ``.shards`` of the manifest (None when not recorded)."""
    count = None if manifest is None else (manifest.splits or {}).get(split)
    if count is None:
        return None
    return count.samples if key == "samples" else count.shards


def split_shards(
    root: Path, split: str, manifest: Manifest | None = None
) -> list[tuple[Path, ShardEntry | None]]:
    """The shards of a split with their manifest entries, checked against the manifest.

    A shard the manifest lists but the folder lacks (or the other way round), or a
    shard count that differs from ``splits[split].shards``, is a DataError: a deleted
    shard must not silently shrink the data set.
    """
    root = Path(root)
    paths = shard_paths(root, split)
    manifest_path = root / MANIFEST_FILE
    expected = None if manifest is None else manifest.shard_entries(split)
    if expected is not None:
        on_disk = {p.name for p in paths}
        missing = sorted(set(expected) - on_disk)
        if missing:
            raise DataError(
                f"{root / split}: shard(s) {missing} listed in {manifest_path} are missing"
            )
        extra = sorted(on_disk - set(expected))
        if extra:
            raise DataError(
                f"{root / split}: shard(s) {extra} are not listed in {manifest_path}; "
                "they belong to another conversion"
            )
    count = _manifest_count(manifest, split, "shards")
    if count is not None and count != len(paths):
        raise DataError(
            f"{root / split}: {len(paths)} shard(s), {manifest_path} says {count}; "
            "a shard was deleted or added after conversion"
        )
    if not paths:
        raise DataError(f"{root}/{split}: no shards")
    return [(p, expected.get(p.name) if expected is not None else None) for p in paths]


def check_finite(table: pa.Table, where: str) -> None:
    """Refuse NaN / infinite coordinates in the float columns present in ``table``."""
    ids = table.column("sample_id") if "sample_id" in table.column_names else None
    for name in (*FLOAT_COLUMNS, *OPTIONAL_FLOAT_COLUMNS):
        if name not in table.column_names:
            continue
        column = table.column(name).combine_chunks()
        if isinstance(column, pa.ListArray):
            values = column.values.to_numpy(zero_copy_only=False)
            start = int(column.offsets[0].as_py())
            values = values[start : int(column.offsets[-1].as_py())]
        else:
            values = column.to_numpy(zero_copy_only=False)
        finite = np.isfinite(values)
        if finite.all():
            continue
        bad = int(np.flatnonzero(~finite)[0])
        if isinstance(column, pa.ListArray):
            offsets = column.offsets.to_numpy() - start
            row = int(np.searchsorted(offsets, bad, side="right") - 1)
        else:
            row = bad
        sample = f" (sample {ids[row].as_py()})" if ids is not None else ""
        raise DataError(f"{where}: row {row}{sample}: non-finite value in {name}")


def read_shard(
    path: Path, columns: Sequence[str] | None = None, expected: ShardEntry | None = None
) -> pa.Table:
    """One checked shard (see :func:`open_shard`) as an Arrow table, finite coordinates."""
    handle = open_shard(path, expected)
    try:
        table = handle.read(columns=list(columns) if columns is not None else None)
    except (pa.ArrowException, OSError, ValueError) as error:
        raise DataError(
            f"{path}: cannot read the shard, corrupt? ({type(error).__name__}: {error})"
        ) from None
    check_finite(table, str(path))
    return table


def _manifest_if_any(root: Path) -> Manifest | None:
    return Manifest.read(root) if (Path(root) / MANIFEST_FILE).is_file() else None


def read_split_columns(root: Path, split: str, columns: Sequence[str] | None = None) -> pa.Table:
    """Checked shards of a split (all columns or the given ones) as one Arrow table.

    Every shard is opened through :func:`read_shard`; the shard list and the total row
    count are checked against ``manifest.json`` when the folder has one.
    """
    root = Path(root)
    manifest = _manifest_if_any(root)
    tables = []
    for path, entry in split_shards(root, split, manifest):
        table = read_shard(path, columns, entry)
        if columns is None:
            meta = table.schema.metadata or {}
            float_type = float_type_of_metadata(meta, str(path))
            if manifest is not None and manifest.floats != float_type:
                raise DataError(
                    f"{path}: {float_type} floats, {root / MANIFEST_FILE} says {manifest.floats}"
                )
            try:
                optional = [c for c in table.column_names if c in OPTIONAL_COLUMNS]
                table = table.select([*COLUMNS, *optional])
                table = table.cast(schema_with(optional, float_type).with_metadata(meta))
            except (pa.ArrowException, ValueError) as error:
                raise DataError(
                    f"{path}: columns do not match the trajbench schema ({error})"
                ) from None
        tables.append(table)
    try:
        result = pa.concat_tables(tables, promote_options="none")
    except (pa.ArrowException, ValueError) as error:
        raise DataError(
            f"{root / split}: the shards' columns differ (float type or optional columns; {error})"
        ) from None
    samples = _manifest_count(manifest, split, "samples")
    if samples is not None and samples != result.num_rows:
        raise DataError(
            f"{root / split}: {result.num_rows} samples in the shards, "
            f"{root / 'manifest.json'} says {samples}"
        )
    return result


def split_row_count(root: Path, split: str) -> int:
    """Samples of a split from the shard footers only (cheap), checked like :func:`read_split`:
    the shard list and row counts against the manifest, every footer readable."""
    root = Path(root)
    manifest = _manifest_if_any(root)
    total = sum(
        open_shard(path, entry).metadata.num_rows
        for path, entry in split_shards(root, split, manifest)
    )
    samples = _manifest_count(manifest, split, "samples")
    if samples is not None and samples != total:
        raise DataError(
            f"{root / split}: {total} samples in the shards, {root / 'manifest.json'} says {samples}"
        )
    return total


def read_split(root: Path, split: str) -> pa.Table:
    """All shards of a split as one Arrow table, checked (see :func:`read_split_columns`)."""
    return read_split_columns(root, split, None)


def verify_split(root: Path, split: str) -> int:
    """Check every shard of a split against its manifest sha256; returns the shard count."""
    root = Path(root)
    manifest = Manifest.read(root)
    pairs = split_shards(root, split, manifest)
    for path, entry in pairs:
        if entry is None or entry.sha256 is None:
            raise DataError(
                f"{root / MANIFEST_FILE}: no checksum for {path}; the folder was converted "
                "by an older trajbench (convert again to get checksums)"
            )
        open_shard(path, entry)
        digest = file_sha256(path)
        if digest != entry.sha256:
            raise DataError(
                f"{path}: sha256 {digest[:16]}... differs from the manifest's "
                f"{entry.sha256[:16]}...; the file changed after conversion"
            )
    return len(pairs)
