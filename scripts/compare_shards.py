"""Compare two shard folders column by column: the same input converted by two versions.

    python scripts/compare_shards.py BEFORE AFTER [--ignore-manifest-key K ...]

For every ``<split>/shard-*.parquet`` of either folder: both must exist, hold the same
rows, and every column of one must equal the other's (``pyarrow.Table.column(c).equals``:
same type, same values, same nulls); the maps (``maps/*.wkb``) must be byte-identical,
and the manifests equal but for the keys named (``shards`` sha256s follow the file
metadata, so compare them with ``--ignore-manifest-key splits`` when the metadata is
expected to differ). Prints one JSON summary; exits 1 when anything differs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq


def compare(before: Path, after: Path, ignore: set[str]) -> dict[str, Any]:
    """The differences between two shard folders (module docstring)."""
    shards_a = {p.relative_to(before) for p in before.glob("*/shard-*.parquet")}
    shards_b = {p.relative_to(after) for p in after.glob("*/shard-*.parquet")}
    result: dict[str, Any] = {
        "shards": len(shards_a & shards_b),
        "rows": 0,
        "only_before": sorted(map(str, shards_a - shards_b)),
        "only_after": sorted(map(str, shards_b - shards_a)),
        "columns_differing": {},
        "columns_missing": {},
        "file_metadata_equal": True,
    }
    for shard in sorted(shards_a & shards_b):
        file_a, file_b = pq.ParquetFile(before / shard), pq.ParquetFile(after / shard)
        table_a, table_b = file_a.read(), file_b.read()
        result["rows"] += table_a.num_rows
        names_a, names_b = set(table_a.column_names), set(table_b.column_names)
        if names_a != names_b:
            result["columns_missing"][str(shard)] = sorted(names_a ^ names_b)
        differing = [
            c
            for c in table_a.column_names
            if c in names_b
            and (
                table_a.num_rows != table_b.num_rows
                or not table_a.column(c).equals(table_b.column(c))
            )
        ]
        if differing:
            result["columns_differing"][str(shard)] = differing
        if file_a.schema_arrow.metadata != file_b.schema_arrow.metadata:
            result["file_metadata_equal"] = False
    maps_a = {p.name: p.read_bytes() for p in (before / "maps").glob("*.wkb")}
    maps_b = {p.name: p.read_bytes() for p in (after / "maps").glob("*.wkb")}
    result["maps"] = len(maps_a)
    result["maps_differing"] = sorted(
        n for n in set(maps_a) | set(maps_b) if maps_a.get(n) != maps_b.get(n)
    )
    manifest_a = json.loads((before / "manifest.json").read_text())
    manifest_b = json.loads((after / "manifest.json").read_text())
    keys = (set(manifest_a) | set(manifest_b)) - ignore
    result["manifest_keys_differing"] = sorted(
        k for k in keys if manifest_a.get(k) != manifest_b.get(k)
    )
    return result


def identical(result: dict[str, Any]) -> bool:
    """Whether :func:`compare` found no difference."""
    return not (
        result["only_before"]
        or result["only_after"]
        or result["columns_differing"]
        or result["columns_missing"]
        or result["maps_differing"]
        or result["manifest_keys_differing"]
        or not result["file_metadata_equal"]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--ignore-manifest-key", action="append", default=[])
    args = parser.parse_args()
    result = compare(args.before, args.after, set(args.ignore_manifest_key))
    result["identical"] = identical(result)
    print(json.dumps(result, indent=2))
    sys.exit(0 if result["identical"] else 1)


if __name__ == "__main__":
    main()
