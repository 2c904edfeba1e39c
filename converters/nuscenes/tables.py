"""The nuScenes metadata tables, parsed once into arrays with every reference checked.

Reading
-------
The six metadata tables the prediction task needs (scene, sample, sample_annotation,
instance, category, log) are parsed once with :mod:`json`; each record is reduced to
the fields used (flat arrays of numbers, integer indices instead of token strings)
while it is parsed, so the big ``sample_annotation`` table never exists as a list of
dicts. Every reference is resolved and checked up front, together with the split file
and the map files, so that bad input fails with a :class:`DataError` that names the
file and the record *before* any shard is written.

Categories -> agent types
-------------------------
``vehicle.bicycle`` and ``vehicle.motorcycle`` -> ``cyclist`` (nuScenes boxes a
two-wheeler together with its rider, so the box is the cyclist); every other
``vehicle.*`` -> ``vehicle``; ``human.pedestrian.*`` -> ``pedestrian``; ``animal``,
``movable_object.*`` and ``static_object.*`` are not agents and are dropped. Only the
coordinates of agents in the converted scenes are read, so only those must be finite.
"""

from __future__ import annotations

from array import array
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import repeat
from pathlib import Path
from typing import Any

import numpy as np

from trajbench import schema
from trajbench.converters.geometry import yaw_from_quaternion
from trajbench.core.errors import DataError
from trajbench.core.io import check_file_name, parse_json_text, printable, read_regular_bytes

TABLES = ("category", "log", "scene", "sample", "instance", "sample_annotation")


def agent_type_of_category(name: str) -> int:
    """schema.AGENT_TYPES code of a nuScenes category name, or -1 for non-agents."""
    if name in ("vehicle.bicycle", "vehicle.motorcycle"):
        return schema.AGENT_TYPES["cyclist"]
    if name.startswith("vehicle."):
        return schema.AGENT_TYPES["vehicle"]
    if name.startswith("human.pedestrian."):
        return schema.AGENT_TYPES["pedestrian"]
    return -1


class _Columns:
    """Reduces each record of a table to typed columns while :func:`json.loads` parses it.

    ``fields`` maps a field name to its kind: ``str``, ``int`` (an integer, e.g. a
    timestamp), ``vec3`` / ``vec4`` (a list of that many numbers; stored flat as float64),
    ``ref`` (a token of another table, resolved through ``refs[name]`` to an index; -2
    when it names nothing) or ``ptr`` (a token of this table or "", resolved later).
    The per-record work is a few appends; types are checked per column afterwards, and
    a record that does not fit is diagnosed field by field for the error message. The
    hook sees every JSON object, nested ones too: one that does not fit is returned as a
    :class:`_Unfit` (its partial appends undone) and reported only where it is a
    record of the table or the value of a field the table reads. Duplicate keys in an
    object are refused.
    """

    def __init__(
        self, path: Path, fields: Mapping[str, str], refs: Mapping[str, Mapping[str, int]]
    ):
        self.path = path
        self.fields = dict(fields)
        self.count = 0
        self.strings: dict[str, list[str]] = {}
        self.numbers: dict[str, array] = {}
        self.ints: dict[str, array] = {}
        ops: list[tuple[str, Callable[[Any], Any]]] = []
        for name, kind in self.fields.items():
            if kind in ("str", "ptr"):
                self.strings[name] = []
                ops.append((name, self.strings[name].append))
            elif kind in ("vec3", "vec4"):
                self.numbers[name] = array("d")
                ops.append((name, self._vector(self.numbers[name], 3 if kind == "vec3" else 4)))
            elif kind == "ref":
                self.ints[name] = array("q")
                ops.append((name, self._reference(self.ints[name], refs[name])))
            elif kind == "int":
                self.ints[name] = array("q")
                ops.append((name, self.ints[name].append))
            else:
                raise ValueError(f"unknown field kind {kind!r}")
        self._ops = tuple(ops)

    @staticmethod
    def _vector(store: array, size: int) -> Callable[[Any], None]:
        def add(value: Any) -> None:
            if type(value) is not list or len(value) != size:
                raise ValueError
            store.extend(value)

        return add

    @staticmethod
    def _reference(store: array, index: Mapping[str, int]) -> Callable[[Any], None]:
        get = index.get

        def add(value: Any) -> None:
            store.append(get(value, -2))

        return add

    def hook(self, pairs: list[tuple[str, Any]]) -> _Unfit | None:
        record = dict(pairs)
        if len(record) != len(pairs):
            key = next(k for i, (k, _) in enumerate(pairs) if k in dict(pairs[:i]))
            raise DataError(
                f"{self._where(record)}: the key {printable(repr(key))} appears twice in one object"
            )
        try:
            for name, op in self._ops:
                op(record[name])
        except (KeyError, TypeError, ValueError, OverflowError):
            self._undo()
            return _Unfit(record)
        self.count += 1
        return None

    def _undo(self) -> None:
        """Drop the appends of a record that did not fit: every column back to ``count``."""
        for strings in self.strings.values():
            del strings[self.count :]
        for name, numbers in self.numbers.items():
            del numbers[self.count * (3 if self.fields[name] == "vec3" else 4) :]
        for ints in self.ints.values():
            del ints[self.count :]

    def _where(self, record: Mapping[str, Any], index: int | None = None) -> str:
        token = record.get("token")
        label = f" (token {printable(repr(token))})" if isinstance(token, str) else ""
        return f"{self.path}: record {self.count if index is None else index}{label}"

    def diagnose(self, record: Mapping[str, Any], index: int) -> None:
        """Name the first field of ``record`` (record ``index``) that does not fit; always raises."""
        where = self._where(record, index)
        for name, kind in self.fields.items():
            if name not in record:
                raise DataError(f"{where} lacks the field {name!r}")
            value = record[name]
            if isinstance(value, dict):
                raise DataError(f"{where}: field {name!r} holds a JSON object, expected a {kind}")
            if kind in ("str", "ptr", "ref") and not isinstance(value, str):
                raise DataError(f"{where}: field {name!r} must be a string, got {_shown(value)}")
            if kind == "int" and (
                isinstance(value, bool) or not isinstance(value, int) or abs(value) >= 2**63
            ):
                raise DataError(f"{where}: field {name!r} must be an integer, got {_shown(value)}")
            if kind in ("vec3", "vec4"):
                size = 3 if kind == "vec3" else 4
                if (
                    not isinstance(value, list)
                    or len(value) != size
                    or not all(
                        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
                    )
                ):
                    raise DataError(
                        f"{where}: field {name!r} must be a list of {size} numbers, got {_shown(value)}"
                    )
        raise DataError(f"{where}: malformed record")

    def finish(self, targets: Mapping[str, str]) -> None:
        """Column checks after parsing: string types and references that name nothing."""
        tokens = self.strings.get("token")
        for name, column in self.strings.items():
            if set(map(type, column)) - {str}:
                i = next(i for i, v in enumerate(column) if not isinstance(v, str))
                what = "a JSON object" if isinstance(column[i], dict) else _shown(column[i])
                raise DataError(
                    f"{self.path}: record {i}: field {name!r} must be a string, got {what}"
                )
        for name, kind in self.fields.items():
            if kind != "ref":
                continue
            resolved = (
                np.frombuffer(self.ints[name], dtype=np.int64)
                if len(self.ints[name])
                else np.zeros(0, np.int64)
            )
            bad = np.flatnonzero(resolved == -2)
            if len(bad):
                i = int(bad[0])
                token = f" (token {tokens[i]!r})" if tokens is not None else ""
                raise DataError(
                    f"{self.path}: record {i}{token}: {name} names no record of {targets[name]}"
                )


class _Unfit(dict):  # type: ignore[type-arg]
    """A JSON object that is not a record of the table (nested, or malformed)."""


def _shown(value: Any) -> str:
    text = repr(value)
    return printable(text if len(text) <= 80 else text[:80] + "...")


def _read_table(path: Path, columns: _Columns, targets: Mapping[str, str]) -> None:
    if not path.exists() and not path.is_symlink():
        raise DataError(f"{path}: table not found")
    raw = read_regular_bytes(path, "table")
    if not raw.lstrip().startswith(b"["):
        raise DataError(f"{path}: malformed table, expected a JSON list of records")
    parsed = parse_json_text(raw, str(path), "table", hook=columns.hook, short=True)
    del raw
    if not isinstance(parsed, list):
        raise DataError(f"{path}: malformed table, expected a JSON list of records (objects)")
    for i, value in enumerate(parsed):
        if isinstance(value, _Unfit):
            columns.diagnose(value, i)
    if len(parsed) != columns.count or any(v is not None for v in parsed):
        raise DataError(f"{path}: malformed table, expected a JSON list of records (objects)")
    columns.finish(targets)


def _index(tokens: Sequence[str], path: Path) -> dict[str, int]:
    index = {token: i for i, token in enumerate(tokens)}
    if len(index) != len(tokens):
        seen: set[str] = set()
        for i, token in enumerate(tokens):
            if token in seen:
                raise DataError(f"{path}: record {i}: duplicate token {token!r}")
            seen.add(token)
    return index


@dataclass
class NuScenesTables:
    """The metadata of one dataroot version as arrays; tokens resolved to indices.

    ``ann_*`` arrays are per sample_annotation record (table order); pointers are
    indices with -1 for "no record".
    """

    version_dir: Path
    scene_token: list[str]
    scene_name: list[str]
    scene_location: list[str]
    sample_token: list[str]
    sample_time: np.ndarray  # [S] int64 microseconds
    sample_scene: np.ndarray  # [S] int64
    instance_token: list[str]
    instance_type: np.ndarray  # [I] int8 agent type code or -1
    instance_category: list[str]
    ann_token: list[str]
    ann_xy: np.ndarray  # [N, 2] float64 global metres
    ann_yaw: np.ndarray  # [N] float64
    ann_sample: np.ndarray  # [N] int64
    ann_instance: np.ndarray  # [N] int64
    ann_prev: np.ndarray  # [N] int64
    ann_next: np.ndarray  # [N] int64
    ann_quat_norm: np.ndarray | None = None  # [N] float64 norm of the rotation quaternion
    # [N, 2] float64 length, width (m): the annotation's size [width, length, height] swapped
    ann_size: np.ndarray | None = None
    scene_index: dict[str, int] = field(default_factory=dict)  # name -> index
    sample_index: dict[str, int] = field(default_factory=dict)
    instance_index: dict[str, int] = field(default_factory=dict)

    @property
    def paths(self) -> list[Path]:
        return [self.version_dir / f"{name}.json" for name in TABLES]

    def table(self, name: str) -> Path:
        return self.version_dir / f"{name}.json"


def read_tables(dataroot: Path, version: str) -> NuScenesTables:
    """Parse and cross-check the six tables of ``DATAROOT/<version>``."""
    version_dir = Path(dataroot) / version
    if not version_dir.is_dir():
        present = sorted(p.name for p in Path(dataroot).glob("v*") if (p / "scene.json").is_file())
        hint = (
            f"it holds {', '.join(present)}: pass --version {present[0]}"
            if present
            else f"no version folder (v1.0-mini, v1.0-trainval) with scene.json in {dataroot}"
        )
        raise DataError(f"{version_dir}: no such folder; {hint}")

    def table(
        name: str,
        fields: Mapping[str, str],
        refs: Mapping[str, Mapping[str, int]] | None = None,
        targets: Mapping[str, str] | None = None,
    ) -> _Columns:
        columns = _Columns(version_dir / f"{name}.json", fields, refs or {})
        _read_table(columns.path, columns, targets or {})
        return columns

    category = table("category", {"token": "str", "name": "str"})
    category_index = _index(category.strings["token"], category.path)
    log = table("log", {"token": "str", "location": "str"})
    log_index = _index(log.strings["token"], log.path)
    scene = table(
        "scene",
        {"token": "str", "name": "str", "log_token": "ref"},
        {"log_token": log_index},
        {"log_token": "log.json"},
    )
    scene_index = _index(scene.strings["token"], scene.path)
    name_index = _index(scene.strings["name"], scene.path)
    sample = table(
        "sample",
        {"token": "str", "timestamp": "int", "scene_token": "ref"},
        {"scene_token": scene_index},
        {"scene_token": "scene.json"},
    )
    sample_index = _index(sample.strings["token"], sample.path)
    instance = table(
        "instance",
        {"token": "str", "category_token": "ref"},
        {"category_token": category_index},
        {"category_token": "category.json"},
    )
    instance_index = _index(instance.strings["token"], instance.path)
    ann = table(
        "sample_annotation",
        {
            "token": "str",
            "sample_token": "ref",
            "instance_token": "ref",
            "translation": "vec3",
            "size": "vec3",
            "rotation": "vec4",
            "prev": "ptr",
            "next": "ptr",
        },
        {"sample_token": sample_index, "instance_token": instance_index},
        {"sample_token": "sample.json", "instance_token": "instance.json"},
    )
    ann_index = _index(ann.strings["token"], ann.path)
    if "" in ann_index:
        raise DataError(f"{ann.path}: record {ann_index['']} has an empty token")
    ann_index[""] = -1  # "" ends a chain
    pointers = {}
    for name in ("prev", "next"):
        resolved = np.fromiter(
            map(ann_index.get, ann.strings[name], repeat(-2)), dtype=np.int64, count=ann.count
        )
        bad = np.flatnonzero(resolved == -2)
        if len(bad):
            i = int(bad[0])
            raise DataError(
                f"{ann.path}: record {i} (token {ann.strings['token'][i]!r}): {name} "
                f"{ann.strings[name][i]!r} names no record of sample_annotation.json"
            )
        pointers[name] = resolved
    del ann.strings["prev"], ann.strings["next"]

    category_names = category.strings["name"]
    category_type = np.array([agent_type_of_category(n) for n in category_names], dtype=np.int8)
    instance_category_idx = np.frombuffer(instance.ints["category_token"], dtype=np.int64)
    log_location = log.strings["location"]
    for i, location in enumerate(log_location):  # names maps/expansion/<location>.json
        check_file_name(location, "location", f"{log.path}: record {i}")
    scene_log = np.frombuffer(scene.ints["log_token"], dtype=np.int64)
    translation = np.frombuffer(ann.numbers["translation"], dtype=np.float64).reshape(-1, 3)
    rotation = np.frombuffer(ann.numbers["rotation"], dtype=np.float64).reshape(-1, 4)
    size = np.frombuffer(ann.numbers["size"], dtype=np.float64).reshape(-1, 3)
    with np.errstate(invalid="ignore", over="ignore"):
        yaw = yaw_from_quaternion(rotation)
        quat_norm = np.sqrt(np.sum(rotation * rotation, axis=1))
    ann_sample = np.frombuffer(ann.ints["sample_token"], dtype=np.int64)
    ann_instance = np.frombuffer(ann.ints["instance_token"], dtype=np.int64)
    ann_time = np.frombuffer(sample.ints["timestamp"], dtype=np.int64)[ann_sample]
    _check_links(ann.path, ann.strings["token"], pointers, ann_instance, ann_time)
    return NuScenesTables(
        version_dir=version_dir,
        scene_token=scene.strings["token"],
        scene_name=scene.strings["name"],
        scene_location=[log_location[int(i)] for i in scene_log],
        sample_token=sample.strings["token"],
        sample_time=np.frombuffer(sample.ints["timestamp"], dtype=np.int64).copy(),
        sample_scene=np.frombuffer(sample.ints["scene_token"], dtype=np.int64).copy(),
        instance_token=instance.strings["token"],
        instance_type=category_type[instance_category_idx]
        if len(instance_category_idx)
        else np.zeros(0, np.int8),
        instance_category=[category_names[int(i)] for i in instance_category_idx],
        ann_token=ann.strings["token"],
        ann_xy=translation[:, :2].copy(),
        ann_yaw=yaw,
        ann_sample=np.frombuffer(ann.ints["sample_token"], dtype=np.int64).copy(),
        ann_instance=np.frombuffer(ann.ints["instance_token"], dtype=np.int64).copy(),
        ann_prev=pointers["prev"],
        ann_next=pointers["next"],
        ann_quat_norm=quat_norm,
        ann_size=size[:, [1, 0]].copy(),
        scene_index=name_index,
        sample_index=sample_index,
        instance_index=instance_index,
    )


def _check_links(
    path: Path,
    tokens: Sequence[str],
    pointers: Mapping[str, np.ndarray],
    instance: np.ndarray,
    time: np.ndarray,
) -> None:
    """``next`` must name a later annotation of the same instance, ``prev`` an earlier one.

    With time strictly increasing along ``next`` (decreasing along ``prev``) no chain can
    loop: this rules out a record that points to itself and every longer cycle.
    """
    for name, later in (("next", True), ("prev", False)):
        pointer = pointers[name]
        linked = np.flatnonzero(pointer >= 0)
        other = pointer[linked]
        wrong_order = time[other] <= time[linked] if later else time[other] >= time[linked]
        bad = (other == linked) | (instance[other] != instance[linked]) | wrong_order
        if not bad.any():
            continue
        i = int(linked[np.flatnonzero(bad)[0]])
        j = int(pointer[i])
        if i == j:
            why = "points to the record itself (a loop)"
        elif instance[i] != instance[j]:
            why = f"names record {j} (token {tokens[j]!r}) of another instance"
        else:
            order = "later" if later else "earlier"
            why = (
                f"names record {j} (token {tokens[j]!r}), which is not {order} "
                f"(timestamps {int(time[i])} -> {int(time[j])}); chains must run forward in time"
            )
        raise DataError(f"{path}: record {i} (token {tokens[i]!r}): {name} {why}")
