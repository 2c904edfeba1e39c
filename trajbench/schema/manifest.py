"""A shard folder's ``manifest.json`` as a typed record, written and read in one place each.

The converter core writes it (:func:`trajbench.converters.common.run_conversion` builds a
:class:`Manifest` and calls :meth:`Manifest.write`, last, as the commit point); every
reader goes through :meth:`Manifest.read` (the file of a shard folder, checked by
:func:`read_manifest` to be a JSON object of this schema version) or
:meth:`Manifest.from_json` (an object already parsed). The shard readers of
:mod:`trajbench.schema.shards` check the shards against it; ``trajbench.schema.manifest``
re-exports this module. The on-disk format is a contract
and stays as it is: :meth:`Manifest.to_json` gives back exactly the object it was read
from, so a manifest read and written again is the same file byte for byte.

Fields a converter writes (every one may be absent on reading: older, hand-written and
test manifests carry fewer; ``None`` means absent):

- ``schema_version``, ``source`` (the shards' ``source`` column), ``source_label`` (the
  converter's description of its input, with its path), ``data_source`` (the
  ``MANIFEST_*`` wording of :mod:`trajbench.core.sources`), ``fingerprint`` (sha256 of the
  source files), ``config`` (the converter config);
- ``splits``: split -> :class:`SplitCount` (``{"samples": n, "shards": m}``; a bare
  count ``n`` is read as ``{"samples": n}``);
- ``shards``: split -> :class:`ShardEntry` per shard file (file name, rows, bytes, sha256);
- ``history_steps``, ``future_steps``, ``sample_rate_hz``, ``lane_segment_points``;
- ``time_grid`` (schema 2.0): ``{"step_s", "history_steps", "future_steps"}``, the
  :class:`~trajbench.schema.grid.TimeGrid` of every sample (:attr:`Manifest.grid`; a
  1.0 manifest, which has none, is on the nuScenes grid);
- ``float_type``: ``float64`` where the shards store their float list columns in double
  precision (:mod:`trajbench.schema.precision`; AV2), absent for ``float32``
  (:attr:`Manifest.floats`);
- ``nuscenes_version`` and ``locations`` where the converter knows them;
- ``extra``: every other field, verbatim (the converters' own sections: nuScenes'
  ``scenes``, ``scenes_outside_version``, ``category_map``; ScenarioNet's
  ``scenarionet``, ``selection``, ``split``).

A field of the wrong JSON type is a :class:`~trajbench.core.errors.DataError` naming the file
and the field. Part of :mod:`trajbench.schema`: it imports only the schema version, the
atomic writer and the errors (so the shard readers can use it without a cycle).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trajbench.core.errors import DataError
from trajbench.core.io import atomic_write_json, read_json
from trajbench.schema.constants import READABLE_SCHEMA_VERSIONS
from trajbench.schema.grid import NUSCENES_GRID, TimeGrid
from trajbench.schema.precision import DEFAULT_FLOAT_TYPE, check_float_type

MANIFEST_FILE = "manifest.json"

# the typed top-level fields, in the order they are documented
_STRING_FIELDS = ("schema_version", "source", "source_label", "data_source", "fingerprint")
_INT_FIELDS = ("history_steps", "future_steps", "lane_segment_points")
_TYPED = (
    *_STRING_FIELDS,
    "config",
    "splits",
    "shards",
    *_INT_FIELDS,
    "sample_rate_hz",
    "time_grid",
    "float_type",
    "nuscenes_version",
    "locations",
)


def read_manifest(root: Path) -> dict[str, Any]:
    """``ROOT/manifest.json`` as parsed JSON, checked to be an object of this schema version
    (:meth:`Manifest.read` gives the typed record)."""
    path = Path(root) / MANIFEST_FILE
    if not path.is_file():
        raise DataError(f"{root}: no manifest.json; is this a trajbench shard folder?")
    manifest = read_json(path, "manifest")
    if not isinstance(manifest, dict):
        raise DataError(f"{path}: expected a JSON object, got {type(manifest).__name__}")
    if manifest.get("schema_version") not in READABLE_SCHEMA_VERSIONS:
        raise DataError(
            f"{path}: schema version {manifest.get('schema_version')!r}, "
            f"this trajbench reads {list(READABLE_SCHEMA_VERSIONS)}; convert the data again"
        )
    return manifest


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _wrong(where: str, name: str, expected: str, value: Any) -> DataError:
    return DataError(f"{where}: field {name!r} must be {expected}, got {value!r}")


@dataclass(frozen=True)
class SplitCount:
    """A split's size: samples, and (when recorded) the number of shard files."""

    samples: int
    shards: int | None = None

    @classmethod
    def from_json(cls, value: Any, where: str, split: str) -> SplitCount:
        name = f"splits.{split}"
        if _is_int(value):
            return cls(samples=value)
        if not isinstance(value, Mapping) or not _is_int(value.get("samples")):
            raise _wrong(where, name, '{"samples": <int>, "shards": <int>} or an integer', value)
        if set(value) - {"samples", "shards"}:
            raise _wrong(where, name, 'an object with only "samples" and "shards"', value)
        shards = value.get("shards")
        if shards is not None and not _is_int(shards):
            raise _wrong(where, f"{name}.shards", "an integer", shards)
        return cls(samples=int(value["samples"]), shards=shards)

    def to_json(self) -> dict[str, int]:
        out = {"samples": self.samples}
        if self.shards is not None:
            out["shards"] = self.shards
        return out


@dataclass(frozen=True)
class ShardEntry:
    """One shard file as the manifest lists it (see :func:`trajbench.schema.shard_record`).

    ``rows``, ``bytes`` and ``sha256`` are ``None`` when not recorded (older manifests).
    """

    file: str
    rows: int | None = None
    bytes: int | None = None
    sha256: str | None = None

    @classmethod
    def from_json(cls, value: Any, where: str, split: str) -> ShardEntry:
        name = f"shards.{split}"
        if not isinstance(value, Mapping) or not isinstance(value.get("file"), str):
            raise _wrong(where, name, 'a list of {"file": <name>, ...} objects', value)
        if set(value) - {"file", "rows", "bytes", "sha256"}:
            raise _wrong(where, name, "entries of file, rows, bytes and sha256", value)
        for key in ("rows", "bytes"):
            if key in value and not _is_int(value[key]):
                raise _wrong(where, f"{name}.{key}", "an integer", value[key])
        if "sha256" in value and not isinstance(value["sha256"], str):
            raise _wrong(where, f"{name}.sha256", "a string", value["sha256"])
        return cls(
            file=value["file"],
            rows=value.get("rows"),
            bytes=value.get("bytes"),
            sha256=value.get("sha256"),
        )

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"file": self.file}
        for key in ("rows", "bytes", "sha256"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        return out


@dataclass(frozen=True)
class Manifest:
    """The content of ``manifest.json`` (see the module docstring for each field)."""

    schema_version: str | None = None
    source: str | None = None
    source_label: str | None = None
    data_source: str | None = None
    fingerprint: str | None = None
    config: dict[str, Any] | None = None
    splits: dict[str, SplitCount] | None = None
    shards: dict[str, tuple[ShardEntry, ...]] | None = None
    history_steps: int | None = None
    future_steps: int | None = None
    sample_rate_hz: float | None = None
    lane_segment_points: int | None = None
    time_grid: TimeGrid | None = None
    float_type: str | None = None
    nuscenes_version: str | None = None
    locations: tuple[str, ...] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    # ------------------------------------------------------------------ reading

    @classmethod
    def read(cls, root: Path | str) -> Manifest:
        """``ROOT/manifest.json`` of a shard folder, checked by :func:`read_manifest`."""
        return cls.from_json(read_manifest(Path(root)), Path(root) / MANIFEST_FILE)

    @classmethod
    def read_existing(cls, root: Path | str) -> Manifest | None:
        """The manifest an earlier conversion left in ``root``, or None (no file, or ``{}``).

        Any schema version (the converter decides what to do with an earlier run);
        raises DataError when the file is not a JSON object.
        """
        path = Path(root) / MANIFEST_FILE
        if not path.is_file():
            return None
        data = read_json(path, "manifest")
        if not isinstance(data, dict):
            raise DataError(f"{path}: expected a JSON object")
        return cls.from_json(data, path) if data else None

    @classmethod
    def from_json(cls, data: Mapping[str, Any], where: Path | str = MANIFEST_FILE) -> Manifest:
        """The typed record of a parsed manifest; ``where`` names it in errors."""
        place = str(where)
        values: dict[str, Any] = {}
        for name in _STRING_FIELDS + ("nuscenes_version",):
            if name in data and not isinstance(data[name], str):
                raise _wrong(place, name, "a string", data[name])
            values[name] = data.get(name)
        for name in _INT_FIELDS:
            if name in data and not _is_int(data[name]):
                raise _wrong(place, name, "an integer", data[name])
            values[name] = data.get(name)
        rate = data.get("sample_rate_hz")
        if "sample_rate_hz" in data and not (_is_int(rate) or isinstance(rate, float)):
            raise _wrong(place, "sample_rate_hz", "a number", rate)
        values["sample_rate_hz"] = rate
        if "time_grid" in data:
            values["time_grid"] = TimeGrid.from_json(data["time_grid"], place)
        if "float_type" in data:
            values["float_type"] = check_float_type(data["float_type"], place)
        if "config" in data and not isinstance(data["config"], dict):
            raise _wrong(place, "config", "an object", data["config"])
        values["config"] = data.get("config")
        if "splits" in data:
            splits = data["splits"]
            if not isinstance(splits, Mapping):
                raise _wrong(place, "splits", "an object {split: counts}", splits)
            values["splits"] = {
                str(s): SplitCount.from_json(v, place, str(s)) for s, v in splits.items()
            }
        if "shards" in data:
            shards = data["shards"]
            if not isinstance(shards, Mapping) or not all(
                isinstance(v, list) for v in shards.values()
            ):
                raise _wrong(place, "shards", "an object {split: [shard entries]}", shards)
            values["shards"] = {
                str(s): tuple(ShardEntry.from_json(e, place, str(s)) for e in entries)
                for s, entries in shards.items()
            }
        if "locations" in data:
            locations = data["locations"]
            if not isinstance(locations, list) or not all(isinstance(v, str) for v in locations):
                raise _wrong(place, "locations", "a list of strings", locations)
            values["locations"] = tuple(locations)
        extra = {k: v for k, v in data.items() if k not in _TYPED}
        return cls(**values, extra=extra)

    # ------------------------------------------------------------------ writing

    def to_json(self) -> dict[str, Any]:
        """The JSON object: the fields that are set, and ``extra`` verbatim."""
        out: dict[str, Any] = dict(self.extra)
        for name in _TYPED:
            value = getattr(self, name)
            if value is None:
                continue
            if name == "splits":
                value = {s: count.to_json() for s, count in value.items()}
            elif name == "shards":
                value = {s: [e.to_json() for e in entries] for s, entries in value.items()}
            elif name == "locations":
                value = list(value)
            elif name == "time_grid":
                value = value.to_json()
            out[name] = value
        return out

    def with_fields(self, fields: Mapping[str, Any], where: Path | str = MANIFEST_FILE) -> Manifest:
        """A copy with the JSON ``fields`` set (typed ones checked, the rest into ``extra``)."""
        return Manifest.from_json({**self.to_json(), **fields}, where)

    def write(self, root: Path | str) -> Path:
        """Write ``ROOT/manifest.json`` atomically (key-sorted, indented; never NaN)."""
        path = Path(root) / MANIFEST_FILE
        atomic_write_json(path, self.to_json(), allow_nan=False)
        return path

    # ------------------------------------------------------------------ questions

    @property
    def grid(self) -> TimeGrid:
        """The samples' time grid: ``time_grid``; without one (schema 1.0, hand-written
        manifests) the nuScenes grid, whose lengths a 1.0 converter wrote."""
        return self.time_grid if self.time_grid is not None else NUSCENES_GRID

    @property
    def floats(self) -> str:
        """The shards' float type: ``float_type``, ``float32`` where none is recorded."""
        return self.float_type if self.float_type is not None else DEFAULT_FLOAT_TYPE

    def split_names(self, root: Path | str) -> list[str]:
        """The splits the manifest lists, in its order; when it lists none, the split
        folders under ``root`` (sorted; ``maps/`` holds the drivable areas, no split)."""
        if self.splits:
            return list(self.splits)
        return sorted(p.name for p in Path(root).iterdir() if p.is_dir() and p.name != "maps")

    def shard_entries(self, split: str) -> dict[str, ShardEntry] | None:
        """The split's shard entries by file name; None when the manifest lists none for it."""
        if self.shards is None or split not in self.shards:
            return None
        return {entry.file: entry for entry in self.shards[split]}

    def sample_counts(self) -> dict[str, int]:
        """Samples per split, in the manifest's order ({} when it lists no splits)."""
        return {split: count.samples for split, count in (self.splits or {}).items()}

    @property
    def dataset_version(self) -> str | None:
        """The nuScenes version: ``nuscenes_version``, else a hand-written ``version`` field."""
        if self.nuscenes_version is not None:
            return self.nuscenes_version
        version = self.extra.get("version")
        return version if isinstance(version, str) else None


def as_manifest(manifest: Manifest | Mapping[str, Any], root: Path | str) -> Manifest:
    """``manifest`` as the typed record: a :class:`Manifest` as it is, the parsed JSON of
    ``ROOT/manifest.json`` through :meth:`Manifest.from_json` (errors name that file)."""
    if isinstance(manifest, Manifest):
        return manifest
    return Manifest.from_json(manifest, Path(root) / MANIFEST_FILE)
