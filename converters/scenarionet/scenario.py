"""One ScenarioNet scenario dict -> a checked :class:`Scenario` (tracks at 10 Hz, metadata, map).

The time grid (package docstring): step ``s`` is at ``0.1 s``, every
:data:`STEPS_PER_KEYFRAME`-th step is a 2 Hz keyframe.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from converters.common import check_coordinates
from trajbench.core.errors import DataError

SOURCE = "scenarionet"
STEPS_PER_KEYFRAME = 5  # 10 Hz steps per 2 Hz keyframe
STEP_SECONDS = 0.1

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


def _text(value: Any) -> str:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return str(value)


def _array(value: Any, where: str, dims: int, min_cols: int = 0) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(f"{where}: expected a numeric array, got {type(value).__name__}") from None
    if dims == 2 and array.ndim == 2 and array.shape[1] >= min_cols:
        return array
    if dims == 1 and array.ndim == 2 and array.shape[1] == 1:
        return array[:, 0]
    if dims == 1 and array.ndim == 1:
        return array
    want = f"[n, >={min_cols}]" if dims == 2 else "[n]"
    raise DataError(f"{where}: expected an array of shape {want}, got shape {array.shape}")


def parse_scenario(raw: Any, file: str, where: str) -> Scenario:
    """Check a loaded scenario dict and pull out what the converter uses."""
    if not isinstance(raw, dict):
        raise DataError(f"{where}: not a ScenarioNet scenario (a {type(raw).__name__}, not a dict)")
    missing = [k for k in ("length", "metadata", "tracks", "map_features") if k not in raw]
    if missing:
        raise DataError(f"{where}: not a ScenarioNet scenario: missing keys {missing}")
    meta = raw["metadata"]
    if not isinstance(meta, dict):
        raise DataError(f"{where}: metadata must be a dict")
    try:
        length = int(raw["length"])
    except (TypeError, ValueError):
        raise DataError(f"{where}: length must be an integer, got {raw['length']!r}") from None
    if length < 1:
        raise DataError(f"{where}: length must be >= 1, got {length}")

    # 10 Hz only: keyframes are every 5th step
    ts = meta.get("ts")
    rate = meta.get("sample_rate")
    if rate is not None:
        try:
            step = float(rate)
        except (TypeError, ValueError):
            raise DataError(
                f"{where}: metadata.sample_rate must be a number of seconds, got {rate!r}"
            ) from None
        if abs(step - STEP_SECONDS) > 1e-6:
            raise DataError(
                f"{where}: sample_rate {rate} s; this converter reads 10 Hz (0.1 s) scenarios"
            )
    if ts is not None:
        ts_arr = _array(ts, f"{where}: metadata.ts", 1)
        if len(ts_arr) != length:
            raise DataError(f"{where}: metadata.ts has {len(ts_arr)} values, length is {length}")
        steps = np.diff(ts_arr)
        if len(steps) and np.max(np.abs(steps - STEP_SECONDS)) > 0.02:
            raise DataError(
                f"{where}: metadata.ts is not a 10 Hz grid (steps {steps.min():.3f}..{steps.max():.3f} s)"
            )
        timestamps = np.round((ts_arr - ts_arr[0]) * 1e6).astype(np.int64)
    elif rate is not None:
        timestamps = np.arange(length, dtype=np.int64) * 100_000
    else:
        raise DataError(
            f"{where}: metadata has neither sample_rate nor ts; cannot tell the time step"
        )

    scenario_id = _text(meta.get("scenario_id", meta.get("id", raw.get("id", ""))))
    if not scenario_id:
        raise DataError(f"{where}: no scenario id (metadata.scenario_id / metadata.id / id)")
    dataset = _text(meta.get("dataset", "unknown"))
    version = _text(raw.get("version", meta.get("version", "")))
    location = meta.get("map")
    location = _text(location) if location else f"{dataset}-{scenario_id}"
    sdc = meta.get("sdc_id")

    if not isinstance(raw["tracks"], dict):
        raise DataError(f"{where}: tracks must be a dict keyed by object id")
    tracks: dict[str, Track] = {}
    for object_id, record in raw["tracks"].items():
        oid = _text(object_id)
        here = f"{where}: track {oid}"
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
        valid = _array(state["valid"], f"{here}: valid", 1) > 0.5
        for name, values in (("position", position), ("heading", heading), ("valid", valid)):
            if len(values) != length:
                raise DataError(
                    f"{here}: {name} has {len(values)} steps, the scenario has {length}"
                )
        usable = valid & np.all(np.isfinite(position), axis=1) & np.isfinite(heading)
        if np.any(valid & ~usable):
            bad = int(np.flatnonzero(valid & ~usable)[0])
            raise DataError(f"{here}: non-finite position or heading at valid step {bad}")
        check_coordinates(position[valid], f"{here}: position")
        raw_type = _text(record.get("type", ""))
        tracks[oid] = Track(
            object_id=oid,
            raw_type=raw_type,
            agent_type=AGENT_TYPE_OF.get(raw_type.upper()),
            position=np.where(valid[:, None], position, 0.0),
            heading=np.where(valid, heading, 0.0),
            valid=valid,
        )

    keyframes = len(range(0, length, STEPS_PER_KEYFRAME))
    tokens = meta.get("nuscenes_sample_tokens")
    stamps = meta.get("nuscenes_sample_timestamps")
    for name, given in (("nuscenes_sample_tokens", tokens), ("nuscenes_sample_timestamps", stamps)):
        if given is not None and len(given) != keyframes:
            raise DataError(
                f"{where}: metadata.{name} has {len(given)} entries for {keyframes} keyframes"
            )
    if not isinstance(raw["map_features"], dict):
        raise DataError(f"{where}: map_features must be a dict keyed by feature id")
    return Scenario(
        file=file,
        scenario_id=scenario_id,
        scene_name=scenario_id,
        dataset=dataset,
        version=version,
        location=location,
        length=length,
        sdc_id=_text(sdc) if sdc is not None else None,
        tracks=tracks,
        timestamps_us=timestamps,
        sample_tokens=[_text(t) for t in tokens] if tokens is not None else None,
        keyframe_timestamps=[int(t) for t in stamps] if stamps is not None else None,
        synthetic=bool(meta.get("synthetic", False)),
        map_features={_text(k): v for k, v in raw["map_features"].items()},
    )
