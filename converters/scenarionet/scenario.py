"""One ScenarioNet scenario dict -> a checked :class:`Scenario` (tracks at 10 Hz, metadata, map).

The time grid (package docstring): step ``s`` is at ``0.1 s``, every
:data:`STEPS_PER_KEYFRAME`-th step is a 2 Hz keyframe.

Every field read is checked by type, shape and range before it is used (the schema in
``docs/reliability.md``): numbers are real (no complex, no strings, finite), names are
text, ids are unique after decoding (``'id'`` and ``b'id'`` are one id), the sample
tokens are unique and their timestamps strictly increase, ``sdc_id`` names a track and
the location (``metadata.map``) is a safe file name, since it names ``maps/<location>``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trajbench.converters.common import check_coordinates
from trajbench.core.errors import DataError
from trajbench.core.io import check_file_name, printable

SOURCE = "scenarionet"
STEPS_PER_KEYFRAME = 5  # 10 Hz steps per 2 Hz keyframe
STEP_SECONDS = 0.1
MAX_STEPS = 1_000_000  # 10 Hz steps of one scenario (28 hours; a real one is <= 20 s)

AGENT_TYPE_OF: dict[str, str] = {
    "VEHICLE": "vehicle",
    "TYPE_VEHICLE": "vehicle",
    "PEDESTRIAN": "pedestrian",
    "TYPE_PEDESTRIAN": "pedestrian",
    "CYCLIST": "cyclist",
    "TYPE_CYCLIST": "cyclist",
}


@dataclass
class Track:
    """One object's track at 10 Hz (global metres)."""

    object_id: str
    raw_type: str
    agent_type: str | None  # "vehicle" | "pedestrian" | "cyclist" | None (dropped)
    position: np.ndarray  # [T, 2], zero where invalid
    heading: np.ndarray  # [T], zero where invalid
    valid: np.ndarray  # [T] bool
    # [T, 2] length, width (m) of the box, zero where invalid or where the record has none
    size: np.ndarray | None = None


@dataclass
class Scenario:
    """A parsed ScenarioNet scenario."""

    file: str  # key of the scenario in the folder (relative path)
    scenario_id: str
    scene_name: str
    dataset: str
    version: str
    location: str
    length: int
    sdc_id: str | None
    tracks: dict[str, Track]
    timestamps_us: np.ndarray  # [T] int64
    sample_tokens: list[str] | None  # one per keyframe, when the file carries them
    keyframe_timestamps: list[int] | None
    synthetic: bool  # metadata.synthetic: made by a generator, not recorded
    map_features: dict[str, Any] = field(repr=False)
    current_time_index: int | None = None  # metadata.current_time_index (Waymo's 10)


def _text(value: Any) -> str:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return str(value)


def _name(value: Any, where: str, allow_int: bool = False) -> str:
    """A text field (``str`` or ``bytes``; with ``allow_int`` an integer id too)."""
    if isinstance(value, (str, bytes)) or (
        allow_int and isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    ):
        return _text(value)
    raise DataError(f"{where}: expected text, got {type(value).__name__} {_shown(value)}")


def _shown(value: Any) -> str:
    text = repr(value)
    return printable(text if len(text) <= 80 else text[:80] + "...")


def _array(value: Any, where: str, dims: int, min_cols: int = 0) -> np.ndarray:
    """``value`` as a float64 array of the given shape; only booleans, integers and real
    floats are numbers (a complex, string, object or ragged array is refused)."""
    try:
        raw = value if isinstance(value, np.ndarray) else np.asarray(value)
    except (TypeError, ValueError, OverflowError):
        raw = None
    if raw is None or raw.dtype.kind not in "biuf":
        kind = type(value).__name__ if raw is None else f"{type(value).__name__} of {raw.dtype}"
        raise DataError(f"{where}: expected a real numeric array, got {kind}")
    array = raw.astype(np.float64, copy=False)
    if dims == 2 and array.ndim == 2 and array.shape[1] >= min_cols:
        return array
    if dims == 1 and array.ndim == 2 and array.shape[1] == 1:
        return array[:, 0]
    if dims == 1 and array.ndim == 1:
        return array
    want = f"[n, >={min_cols}]" if dims == 2 else "[n]"
    raise DataError(f"{where}: expected an array of shape {want}, got shape {array.shape}")


def unique_names(keys: Iterable[Any], where: str, what: str) -> dict[str, Any]:
    """``{decoded key: key}``; two keys that decode to one name (``'id'`` and ``b'id'``) or
    a key that is not text (or an integer id) are refused."""
    names: dict[str, Any] = {}
    for key in keys:
        name = _name(key, f"{where}: {what} key", allow_int=True)
        if name in names:
            raise DataError(
                f"{where}: {what} {printable(repr(name))} appears twice "
                f"(as {printable(repr(names[name]))} and {printable(repr(key))})"
            )
        names[name] = key
    return names


def _time_grid(meta: dict[str, Any], length: int, where: str) -> np.ndarray:
    """Microseconds of each 10 Hz step from ``metadata.ts`` or ``metadata.sample_rate``."""
    ts = meta.get("ts")
    rate = meta.get("sample_rate")
    if rate is not None:
        if isinstance(rate, bool) or not isinstance(rate, (int, float, np.integer, np.floating)):
            raise DataError(
                f"{where}: metadata.sample_rate must be a number of seconds, got {_shown(rate)}"
            )
        step = float(rate)
        if not math.isfinite(step) or abs(step - STEP_SECONDS) > 1e-6:
            raise DataError(
                f"{where}: sample_rate {step} s; this converter reads 10 Hz (0.1 s) scenarios"
            )
    if ts is not None:
        ts_arr = _array(ts, f"{where}: metadata.ts", 1)
        if len(ts_arr) != length:
            raise DataError(f"{where}: metadata.ts has {len(ts_arr)} values, length is {length}")
        if not np.all(np.isfinite(ts_arr)):
            bad = int(np.flatnonzero(~np.isfinite(ts_arr))[0])
            raise DataError(f"{where}: metadata.ts[{bad}] is not a finite time")
        steps = np.diff(ts_arr)
        if len(steps) and np.max(np.abs(steps - STEP_SECONDS)) > 0.02:
            raise DataError(
                f"{where}: metadata.ts is not a 10 Hz grid (steps {steps.min():.3f}..{steps.max():.3f} s)"
            )
        return np.round((ts_arr - ts_arr[0]) * 1e6).astype(np.int64)
    if rate is not None:
        return np.arange(length, dtype=np.int64) * 100_000
    raise DataError(f"{where}: metadata has neither sample_rate nor ts; cannot tell the time step")


def _keyframe_lists(
    meta: dict[str, Any], keyframes: int, where: str
) -> tuple[list[str] | None, list[int] | None]:
    """``nuscenes_sample_tokens`` (unique text) and ``nuscenes_sample_timestamps``
    (integers >= 0, strictly increasing), one per keyframe, when present."""
    found: dict[str, list[Any] | None] = {}
    for name in ("nuscenes_sample_tokens", "nuscenes_sample_timestamps"):
        given = meta.get(name)
        if isinstance(given, np.ndarray) and given.ndim == 1:
            given = given.tolist()
        if given is not None and not isinstance(given, (list, tuple)):
            raise DataError(
                f"{where}: metadata.{name} must be a list (one per keyframe), got {_shown(given)}"
            )
        if given is not None and len(given) != keyframes:
            raise DataError(
                f"{where}: metadata.{name} has {len(given)} entries for {keyframes} keyframes"
            )
        found[name] = list(given) if given is not None else None
    tokens = found["nuscenes_sample_tokens"]
    names = None
    if tokens is not None:
        names = [
            _name(t, f"{where}: metadata.nuscenes_sample_tokens[{i}]") for i, t in enumerate(tokens)
        ]
        if len(set(names)) != len(names):
            first = next(t for i, t in enumerate(names) if t in names[:i])
            raise DataError(
                f"{where}: metadata.nuscenes_sample_tokens holds {printable(repr(first))} twice; "
                "each keyframe is its own sample"
            )
    stamps = found["nuscenes_sample_timestamps"]
    times: list[int] | None = None
    if stamps is not None:
        times = []
        for i, t in enumerate(stamps):
            if isinstance(t, bool) or not isinstance(t, (int, np.integer)) or not 0 <= t < 2**62:
                raise DataError(
                    f"{where}: metadata.nuscenes_sample_timestamps[{i}] must be an integer "
                    f"number of microseconds >= 0, got {_shown(t)}"
                )
            if times and int(t) <= times[-1]:
                raise DataError(
                    f"{where}: metadata.nuscenes_sample_timestamps[{i}] = {int(t)} is not after "
                    f"the previous keyframe's {times[-1]}; time must run forward"
                )
            times.append(int(t))
    return names, times


def parse_scenario(raw: Any, file: str, where: str) -> Scenario:
    """Check a loaded scenario dict and pull out what the converter uses (module doc)."""
    if not isinstance(raw, dict):
        raise DataError(f"{where}: not a ScenarioNet scenario (a {type(raw).__name__}, not a dict)")
    missing = [k for k in ("length", "metadata", "tracks", "map_features") if k not in raw]
    if missing:
        raise DataError(f"{where}: not a ScenarioNet scenario: missing keys {missing}")
    meta = raw["metadata"]
    if not isinstance(meta, dict):
        raise DataError(f"{where}: metadata must be a dict")
    length = raw["length"]
    if isinstance(length, bool) or not isinstance(length, (int, np.integer)):
        raise DataError(f"{where}: length must be an integer, got {_shown(length)}")
    length = int(length)
    if not 1 <= length <= MAX_STEPS:
        raise DataError(f"{where}: length must be in 1..{MAX_STEPS} steps, got {length}")
    timestamps = _time_grid(meta, length, where)

    scenario_id = _name(
        meta.get("scenario_id", meta.get("id", raw.get("id", ""))), f"{where}: scenario id", True
    )
    if not scenario_id:
        raise DataError(f"{where}: no scenario id (metadata.scenario_id / metadata.id / id)")
    dataset = _name(meta.get("dataset", "unknown"), f"{where}: metadata.dataset")
    version = _name(raw.get("version", meta.get("version", "")), f"{where}: version")
    location = meta.get("map")
    if location is not None and location != "":
        location = _name(location, f"{where}: metadata.map")
        check_file_name(location, "location (metadata.map)", where)
    else:
        location = f"{dataset}-{scenario_id}"
        check_file_name(location, "location (<dataset>-<scenario id>, no metadata.map)", where)
    synthetic = meta.get("synthetic", False)
    if not isinstance(synthetic, (bool, np.bool_)):
        raise DataError(
            f"{where}: metadata.synthetic must be true or false, got {_shown(synthetic)}"
        )

    if not isinstance(raw["tracks"], dict):
        raise DataError(f"{where}: tracks must be a dict keyed by object id")
    tracks: dict[str, Track] = {}
    for oid, object_id in unique_names(raw["tracks"], where, "track id").items():
        tracks[oid] = _track(
            raw["tracks"][object_id], oid, length, f"{where}: track {printable(oid)}"
        )
    sdc = meta.get("sdc_id")
    sdc_id = None
    if sdc is not None:
        sdc_id = _name(sdc, f"{where}: metadata.sdc_id", allow_int=True)
        if sdc_id not in tracks:
            raise DataError(
                f"{where}: metadata.sdc_id {printable(repr(sdc_id))} names no track "
                "(the ego would be taken for an ordinary agent)"
            )

    keyframes = len(range(0, length, STEPS_PER_KEYFRAME))
    tokens, stamps = _keyframe_lists(meta, keyframes, where)
    if not isinstance(raw["map_features"], dict):
        raise DataError(f"{where}: map_features must be a dict keyed by feature id")
    features = unique_names(raw["map_features"], where, "map feature id")
    current = meta.get("current_time_index")
    if current is not None and (
        isinstance(current, bool) or not isinstance(current, (int, np.integer))
    ):
        raise DataError(
            f"{where}: metadata.current_time_index must be an integer step, got {current!r}"
        )
    return Scenario(
        file=file,
        scenario_id=scenario_id,
        scene_name=scenario_id,
        dataset=dataset,
        version=version,
        location=location,
        length=length,
        sdc_id=sdc_id,
        tracks=tracks,
        timestamps_us=timestamps,
        sample_tokens=tokens,
        keyframe_timestamps=stamps,
        synthetic=bool(synthetic),
        map_features={name: raw["map_features"][key] for name, key in features.items()},
        current_time_index=int(current) if current is not None else None,
    )


def _track(record: Any, oid: str, length: int, here: str) -> Track:
    """One track record checked: a dict with a ``state`` dict of arrays of ``length`` steps."""
    if (
        not isinstance(record, dict)
        or "state" not in record
        or not isinstance(record["state"], dict)
    ):
        raise DataError(f"{here}: expected a dict with a 'state' dict")
    state = record["state"]
    for key in ("position", "heading", "valid"):
        if key not in state:
            raise DataError(f"{here}: state lacks {key!r}")
    position = _array(state["position"], f"{here}: position", 2, min_cols=2)[:, :2]
    heading = _array(state["heading"], f"{here}: heading", 1)
    valid_values = _array(state["valid"], f"{here}: valid", 1)
    for name, values in (("position", position), ("heading", heading), ("valid", valid_values)):
        if len(values) != length:
            raise DataError(f"{here}: {name} has {len(values)} steps, the scenario has {length}")
    if not np.all(np.isfinite(valid_values)):
        raise DataError(f"{here}: valid holds a non-finite value")
    valid = valid_values > 0.5
    usable = valid & np.all(np.isfinite(position), axis=1) & np.isfinite(heading)
    if np.any(valid & ~usable):
        bad = int(np.flatnonzero(valid & ~usable)[0])
        raise DataError(f"{here}: non-finite position or heading at valid step {bad}")
    check_coordinates(position[valid], f"{here}: position")
    size = _size(state, valid, length, here)
    raw_type = _name(record.get("type", ""), f"{here}: type")
    return Track(
        object_id=oid,
        raw_type=raw_type,
        agent_type=AGENT_TYPE_OF.get(raw_type.upper()),
        position=np.where(valid[:, None], position, 0.0),
        heading=np.where(valid, heading, 0.0),
        valid=valid,
        size=size,
    )


def _size(state: dict[str, Any], valid: np.ndarray, length: int, here: str) -> np.ndarray:
    """The box's [T, 2] length and width from ``state["length"]`` / ``["width"]`` ([T] or
    [T, 1] metres), zero where invalid; zeros (unknown) when the state has neither.

    A valid step's length and width must be finite and >= 0 (DataError naming the step).
    """
    if "length" not in state and "width" not in state:
        return np.zeros((length, 2))
    sides = []
    for key in ("length", "width"):
        if key not in state:
            raise DataError(f"{here}: state has a length or a width but no {key!r}")
        values = _array(state[key], f"{here}: {key}", 1)  # [T] or [T, 1]
        if len(values) != length:
            raise DataError(f"{here}: {key} has {len(values)} steps, the scenario has {length}")
        sides.append(values)
    size = np.stack(sides, axis=1).astype(np.float64)
    bad = valid & ~(np.isfinite(size).all(axis=1) & (size >= 0).all(axis=1))
    if bad.any():
        step = int(np.flatnonzero(bad)[0])
        raise DataError(
            f"{here}: length, width {size[step].tolist()} at valid step {step}: "
            "expected finite sizes >= 0 m"
        )
    return np.where(valid[:, None], size, 0.0)
