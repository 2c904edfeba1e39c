"""The shard plan and what ties a shard to its conversion: metadata keys, pin, fingerprint.

:func:`plan_shards` cuts each split's scenes into fixed-size groups (:class:`ShardJob`);
every shard carries the source fingerprint (:func:`fingerprint_files`) and the
converter config (:func:`config_text`) as Parquet key-value metadata, which
:func:`shard_origin` checks on resume. Also the small file helpers a conversion uses:
stale temporaries, the drivable-area files.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import shapely

from trajbench import schema
from trajbench.converters.common.config import ConvertConfig
from trajbench.core.errors import DataError
from trajbench.core.io import check_file_name


@dataclass(frozen=True)
class ShardJob:
    """One shard to write: a group of scenes of one split."""

    split: str
    index: int
    scenes: tuple[str, ...]

    def path(self, out: Path) -> Path:
        return out / self.split / f"shard-{self.index:05d}.parquet"


def plan_shards(
    scenes_by_split: Mapping[str, Sequence[str]], scenes_per_shard: int
) -> list[ShardJob]:
    """Deterministic shard plan: scenes sorted by name, cut into fixed-size groups."""
    jobs = []
    for split, scenes in scenes_by_split.items():
        ordered = sorted(scenes)
        for i in range(0, len(ordered), scenes_per_shard):
            jobs.append(
                ShardJob(split, i // scenes_per_shard, tuple(ordered[i : i + scenes_per_shard]))
            )
    return jobs


# Parquet key-value metadata of every shard: what it was made from, checked on resume
SHARD_FINGERPRINT_KEY = "trajbench.fingerprint"
SHARD_CONFIG_KEY = "trajbench.config"
SHARD_SOURCE_KEY = "trajbench.source"
PIN_FILE = ".trajbench-convert.json"


def config_text(config: ConvertConfig) -> str:
    """The converter config as stored in each shard's metadata (sorted-key JSON)."""
    return json.dumps(config.to_json(), sort_keys=True)


def shard_origin(path: Path, source: str, fingerprint: str, config: str) -> tuple[str, str]:
    """Whether a shard on disk belongs to this conversion: ``("ok" | "unreadable" | "foreign", why)``.

    A shard belongs when its footer reads (see :func:`trajbench.schema.open_shard`) and its
    key-value metadata names the same source, source fingerprint and converter config.
    """
    try:
        handle = schema.open_shard(path)
    except DataError as error:
        return "unreadable", str(error)
    meta = handle.schema_arrow.metadata or {}

    def get(key: str) -> str:
        return meta.get(key.encode(), b"").decode(errors="replace")

    if get(SHARD_FINGERPRINT_KEY) != fingerprint or get(SHARD_SOURCE_KEY) != source:
        made = get(SHARD_FINGERPRINT_KEY) or "none recorded"
        return (
            "foreign",
            f"made from source fingerprint {made[:16]}, this conversion's is {fingerprint[:16]}",
        )
    if get(SHARD_CONFIG_KEY) != config:
        return (
            "foreign",
            f"made with converter config {get(SHARD_CONFIG_KEY)}, this conversion uses {config}",
        )
    return "ok", ""


# the temporary names trajbench's atomic writers give the files of a conversion:
# ``.<final name>.<random characters>.tmp`` (tempfile.mkstemp)
_OWN_TEMPORARY = re.compile(
    r"\.(manifest\.json|\.trajbench-convert\.json|shard-\d{5}\.parquet"
    r"|[A-Za-z0-9_][A-Za-z0-9_.-]*\.drivable\.wkb)\.[a-z0-9_]+\.tmp"
)


def is_own_temporary(path: Path) -> bool:
    """Whether ``path`` is named as the temporary file of a conversion's atomic write."""
    return bool(_OWN_TEMPORARY.fullmatch(path.name))


def remove_stale_temporaries(out: Path) -> list[Path]:
    """Delete the temporaries of atomic writes a killed run left, and nothing else.

    Only regular files named as a conversion's temporaries (:func:`is_own_temporary`:
    ``.<manifest, pin, shard or drivable-area name>.<random>.tmp``) in ``out``, its split
    folders and ``maps`` go; any other file is the user's and stays. Returns what it removed.
    """
    removed = []
    folders = [out, *sorted(p for p in out.iterdir() if p.is_dir() and not p.is_symlink())]
    for folder in folders:
        for tmp in sorted(folder.glob(".*.tmp")):
            if is_own_temporary(tmp) and tmp.is_file() and not tmp.is_symlink():
                tmp.unlink(missing_ok=True)
                removed.append(tmp)
    return removed


def write_drivable_area(out: Path, location: str, geometry: shapely.Geometry) -> Path:
    """Store a location's drivable area (global coordinates) for the off-road metric.

    ``location`` comes from the input, so it must be a plain file name
    (:func:`trajbench.core.io.check_file_name`); the converters check it while reading.
    """
    check_file_name(location, "location", str(out))
    path = Path(out) / "maps" / f"{location}.drivable.wkb"
    schema.atomic_write_bytes(path, shapely.to_wkb(geometry))
    return path


def fingerprint_files(paths: Iterable[Path], root: Path) -> str:
    """sha256 over (relative path, size, content) of the source files, in sorted order."""
    digest = hashlib.sha256()
    for path in sorted(Path(p) for p in paths):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(str(os.path.getsize(path)).encode())
        with open(path, "rb") as handle:
            for chunk in iter(lambda: handle.read(1 << 20), b""):
                digest.update(chunk)
    return digest.hexdigest()
