"""Motion statistics of converted shards (``SYNTHETIC_STATS.json`` ``motion``).

:func:`shard_motion_stats` measures, on any trajbench shard folder (a converted
synthetic dataroot or the real scenes), how the agents move, with one code path for
both, so that a synthetic dataroot can be compared with real driving
(:func:`compare_motion`). Every quantity is on the 2 Hz grid (dt = 0.5 s) of the shard
rows, between consecutive valid points only; a row's frame is a rigid motion, so
distances and turn angles are frame-free.

Targets (each prediction sample once, by ``sample_id``; history and future, 17 points):

- speed v_i = ||p_{i+1} - p_i|| / dt (m/s);
- longitudinal acceleration |a_i| = |v_{i+1} - v_i| / dt (m/s^2), the change of speed
  between consecutive chords (the along-track component; its sign is dropped so that
  a mean and quantiles describe its size);
- yaw rate |w_i| = |wrap(angle(d_{i+1}) - angle(d_i))| / dt (rad/s) with d the chords,
  where both chords are at least ``MOVING_MPS * dt`` long (a shorter chord's direction
  is annotation noise);
- stopped fraction = share of chords with v < ``STOPPED_MPS``;
- turning fraction = share of samples whose first and last moving chords (history and
  future) differ in direction by more than ``TURN_DEG`` and that have a lane connector
  (an intersection lane) in their map crop: a turn at a junction;
- constant-velocity final error: FDE = ||p0 + 6 s (p0 - p1) / dt - p_12||, p0 the
  current point, p1 the previous, p_12 the 6 s future point (samples with all three);
  its mean is the constant-velocity baseline's minFDE_1.

All agents (every neighbour of every sample, each (agent, timestamp) once: vehicles,
pedestrians and cyclists, parked ones included; the 2 s history, 5 points): speed,
longitudinal acceleration, yaw rate and stopped fraction as above.

:data:`REAL_MOTION_FILE` holds the same statistics of the eight real nuScenes-mini
scenes (``benchmarks/motion_stats.py`` writes it from their converted shards).

A distribution is summarised by its mean and its 10th, 50th and 90th percentiles
(``numpy.percentile``, linear interpolation).
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from trajbench.converters.nuscenes import convert_nuscenes
from trajbench.converters.synthetic.names import STATS_FILE
from trajbench.core.errors import DataError
from trajbench.core.geometry import wrap_angle
from trajbench.schema import FUTURE_STEPS, HISTORY_STEPS, atomic_write_bytes
from trajbench.schema.manifest import Manifest
from trajbench.schema.shards import read_split_columns

DT = 0.5
STOPPED_MPS = 0.5  # a chord slower than this is "stopped"
MOVING_MPS = 2.0  # chords at least this fast have a direction (yaw rate, turns)
TURN_DEG = 30.0  # heading change of a turn
QUANTILES = (10, 50, 90)
# what compare_motion holds to REL_TOLERANCE: every distribution's mean / p10 / p90, and
# the fractions
REL_TOLERANCE = 0.2
COMPARED_KEYS = ("mean", "p10", "p90")
# The resolution of each statistic under millimetre boxes (annotations are rounded to
# 1 mm): speed 1 mm / DT; |acceleration| 1 mm / DT^2; |yaw rate| 1 mm across the
# shortest chord with a direction (MOVING_MPS * DT = 1 m), per DT. compare_motion reports
# whether synthetic and real differ by less than it (``within_resolution``), beside the
# relative test; near zero (the 10th percentiles of |acceleration| and |yaw rate|) a
# relative band is narrower than this resolution.
RESOLUTION = {
    "speed_mps": 0.001 / DT,
    "longitudinal_acceleration_mps2": 0.001 / DT**2,
    "yaw_rate_radps": 0.001 / (MOVING_MPS * DT) / DT,
}
REAL_MOTION_FILE = Path(__file__).with_name("real_motion_stats.json")
_COLUMNS = (
    "sample_id",
    "timestamp",
    "scene_name",
    "target_history",
    "target_history_mask",
    "target_future",
    "target_future_mask",
    "neighbor_count",
    "neighbor_id",
    "neighbor_type",
    "neighbor_history",
    "neighbor_history_mask",
    "lane_is_connector",
)


def summarise(values: np.ndarray) -> dict[str, float]:
    """count, mean and the QUANTILES percentiles of a 1-D sample (NaN when empty)."""
    values = np.asarray(values, dtype=float)
    out: dict[str, float] = {"count": int(values.size)}
    if values.size == 0:
        out.update({"mean": float("nan"), **{f"p{q}": float("nan") for q in QUANTILES}})
        return out
    out["mean"] = float(values.mean())
    for q, v in zip(QUANTILES, np.percentile(values, QUANTILES), strict=True):
        out[f"p{q}"] = float(v)
    return out


def chord_stats(tracks: np.ndarray, masks: np.ndarray) -> dict[str, np.ndarray]:
    """Speeds, |accelerations| and |yaw rates| of tracks (N, T, 2) between valid points,
    and each |yaw rate|'s chord pair's mean speed."""
    d = np.diff(tracks, axis=1)  # (N, T-1, 2)
    ok = masks[:, 1:] & masks[:, :-1]
    v = np.linalg.norm(d, axis=-1) / DT
    acc_ok = ok[:, 1:] & ok[:, :-1]
    acc = np.abs(np.diff(v, axis=1)) / DT
    ang = np.arctan2(d[..., 1], d[..., 0])
    moving = ok & (v >= MOVING_MPS)
    yaw_ok = moving[:, 1:] & moving[:, :-1]
    yaw = np.abs(wrap_angle(np.diff(ang, axis=1))) / DT
    return {
        "speed": v[ok],
        "acceleration": acc[acc_ok],
        "yaw_rate": yaw[yaw_ok],
        "yaw_rate_pair_speed": (0.5 * (v[:, 1:] + v[:, :-1]))[yaw_ok],
    }


def _turning(tracks: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """(N,) bool: first and last moving chords differ by more than TURN_DEG."""
    d = np.diff(tracks, axis=1)
    ok = masks[:, 1:] & masks[:, :-1]
    moving = ok & (np.linalg.norm(d, axis=-1) / DT >= MOVING_MPS)
    any_moving = moving.any(axis=1)
    first = np.argmax(moving, axis=1)
    last = moving.shape[1] - 1 - np.argmax(moving[:, ::-1], axis=1)
    rows = np.arange(len(tracks))
    a0 = np.arctan2(d[rows, first, 1], d[rows, first, 0])
    a1 = np.arctan2(d[rows, last, 1], d[rows, last, 0])
    change = np.abs(wrap_angle(a1 - a0))
    return any_moving & (last > first) & (change > np.radians(TURN_DEG))


def _split_tables(root: Path) -> Iterable[Any]:
    manifest = Manifest.read(root)
    for split in manifest.split_names(root):
        yield read_split_columns(root, split, list(_COLUMNS))


def _flat(column: Any, shape: tuple[int, ...]) -> np.ndarray:
    return np.asarray(column.flatten().to_numpy(zero_copy_only=False)).reshape(shape)


def target_track(row: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """A row's target history and future as one track (H + F, 2) and its mask (H + F,)."""
    hist = np.asarray(row["target_history"], dtype=float).reshape(HISTORY_STEPS, 2)
    fut = np.asarray(row["target_future"], dtype=float).reshape(FUTURE_STEPS, 2)
    mask = np.concatenate(
        [
            np.asarray(row["target_history_mask"], dtype=bool),
            np.asarray(row["target_future_mask"], dtype=bool),
        ]
    )
    return np.concatenate([hist, fut]), mask


def new_neighbours(
    row: Mapping[str, Any], seen: set[tuple[str, str, int]]
) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """The neighbours of ``row`` not in ``seen`` (keys (scene, agent, timestamp), added as
    they are yielded): their index in the row, history (H, 2) and history mask (H,)."""
    ids = list(row["neighbor_id"])
    nh = np.asarray(row["neighbor_history"], dtype=float).reshape(len(ids), HISTORY_STEPS, 2)
    nm = np.asarray(row["neighbor_history_mask"], dtype=bool).reshape(len(ids), HISTORY_STEPS)
    for j, agent in enumerate(ids):
        key = (str(row["scene_name"]), str(agent), int(row["timestamp"]))
        if key in seen:
            continue
        seen.add(key)
        yield j, nh[j], nm[j]


def motion_of_rows(rows: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Motion statistics (see the module docstring) of sample rows (arrays in schema shapes).

    Each row needs ``sample_id``, ``timestamp``, ``scene_name``, the target history /
    future and their masks, ``neighbor_id``, ``neighbor_history`` (n, H, 2) with its mask
    and ``lane_is_connector``.
    """
    seen: set[str] = set()
    seen_agents: set[tuple[str, str, int]] = set()
    target_tracks, target_masks, junction = [], [], []
    agent_tracks, agent_masks = [], []
    for row in rows:
        if row["sample_id"] in seen:
            continue
        seen.add(row["sample_id"])
        track, mask = target_track(row)
        target_tracks.append(track)
        target_masks.append(mask)
        junction.append(bool(np.any(row["lane_is_connector"])))
        for _, history, history_mask in new_neighbours(row, seen_agents):
            agent_tracks.append(history)
            agent_masks.append(history_mask)
    tt = np.array(target_tracks).reshape(-1, HISTORY_STEPS + FUTURE_STEPS, 2)
    tm = np.array(target_masks, dtype=bool).reshape(-1, HISTORY_STEPS + FUTURE_STEPS)
    at = np.array(agent_tracks).reshape(-1, HISTORY_STEPS, 2)
    am = np.array(agent_masks, dtype=bool).reshape(-1, HISTORY_STEPS)
    return {
        "targets": _group_stats(tt, tm, np.array(junction, dtype=bool)),
        "all_agents": _group_stats(at, am, None),
    }


def _group_stats(
    tracks: np.ndarray, masks: np.ndarray, junction: np.ndarray | None
) -> dict[str, Any]:
    chords = chord_stats(tracks, masks)
    out: dict[str, Any] = {
        "tracks": int(len(tracks)),
        "speed_mps": summarise(chords["speed"]),
        "longitudinal_acceleration_mps2": summarise(chords["acceleration"]),
        "yaw_rate_radps": summarise(chords["yaw_rate"]),
        "stopped_fraction": float(np.mean(chords["speed"] < STOPPED_MPS))
        if chords["speed"].size
        else float("nan"),
    }
    if junction is not None:
        out["turning_at_junction_fraction"] = (
            float(np.mean(_turning(tracks, masks) & junction)) if len(tracks) else float("nan")
        )
        cur, prev = HISTORY_STEPS - 1, HISTORY_STEPS - 2
        end = HISTORY_STEPS + FUTURE_STEPS - 1
        ok = masks[:, cur] & masks[:, prev] & masks[:, end]
        p0, p1 = tracks[ok, cur], tracks[ok, prev]
        horizon = FUTURE_STEPS * DT
        pred = p0 + horizon * (p0 - p1) / DT
        out["constant_velocity_fde_6s_m"] = summarise(
            np.linalg.norm(pred - tracks[ok, end], axis=1)
        )
    return out


def shard_rows(root: Path) -> Iterable[dict[str, Any]]:
    """The rows of every split of the shard folder ``root``, with the columns
    :func:`motion_of_rows` reads."""
    for table in _split_tables(Path(root)):
        cols = {name: table.column(name).to_pylist() for name in _COLUMNS}
        for i in range(table.num_rows):
            yield {name: cols[name][i] for name in _COLUMNS}


def shard_motion_stats(root: Path) -> dict[str, Any]:
    """Motion statistics of every split of the shard folder ``root`` (each sample once)."""
    return motion_of_rows(shard_rows(root))


def compare_motion(
    synthetic: Mapping[str, Any], real: Mapping[str, Any], tolerance: float = REL_TOLERANCE
) -> list[dict[str, Any]]:
    """Rows (group, statistic, key, synthetic, real, relative difference, within) of every
    compared figure: each distribution's COMPARED_KEYS and each fraction;
    relative difference = (synthetic - real) / |real|, within iff |difference| <= tolerance;
    ``within_resolution``: |synthetic - real| <= RESOLUTION of the statistic (false for
    the fractions and the constant-velocity error, which have none).
    """
    out: list[dict[str, Any]] = []
    for group in ("targets", "all_agents"):
        for name, real_value in real[group].items():
            if name == "tracks":
                continue
            keys = COMPARED_KEYS if isinstance(real_value, Mapping) else (None,)
            for key in keys:
                r = float(real_value[key] if key else real_value)
                s_value = synthetic[group][name]
                s = float(s_value[key] if key else s_value)
                rel = (s - r) / abs(r) if r else (0.0 if s == r else float("inf"))
                out.append(
                    {
                        "group": group,
                        "statistic": name,
                        "key": key or "value",
                        "synthetic": s,
                        "real": r,
                        "relative_difference": rel,
                        "within": bool(abs(rel) <= tolerance),
                        "within_resolution": bool(
                            name in RESOLUTION and abs(s - r) <= RESOLUTION[name]
                        ),
                    }
                )
    return out


def real_motion_stats() -> dict[str, Any]:
    """The committed motion statistics of the real scenes (``REAL_MOTION_FILE``)."""
    data: dict[str, Any] = json.loads(REAL_MOTION_FILE.read_text())
    return data


def dataroot_rows(dataroot: Path, version: str, prefix: str = "") -> list[dict[str, Any]]:
    """The :func:`shard_rows` of a nuScenes dataroot, converted (default options, every
    prediction split) into a temporary folder; scene names and sample ids start with
    ``prefix`` (so that the rows of several dataroots pool without collisions)."""
    with tempfile.TemporaryDirectory(prefix="trajbench-motion-") as tmp:
        convert_nuscenes(Path(dataroot), Path(tmp) / "shards", version=version, progress=False)
        return [
            {
                **row,
                "scene_name": f"{prefix}{row['scene_name']}",
                "sample_id": f"{prefix}{row['sample_id']}",
            }
            for row in shard_rows(Path(tmp) / "shards")
        ]


def dataroot_motion_stats(dataroot: Path, version: str) -> dict[str, Any]:
    """Motion statistics of a nuScenes dataroot (:func:`dataroot_rows`, every split)."""
    return motion_of_rows(dataroot_rows(dataroot, version))


def motion_report(synthetic: Mapping[str, Any], real: Mapping[str, Any]) -> dict[str, Any]:
    """The ``motion`` entry of ``SYNTHETIC_STATS.json``: both sides and :func:`compare_motion`."""
    rows = compare_motion(synthetic, real["motion"])
    return {
        "synthetic": dict(synthetic),
        "real": dict(real["motion"]),
        "real_source": real["source"],
        "tolerance": REL_TOLERANCE,
        "comparison": rows,
        "within": sum(r["within"] for r in rows),
        "compared": len(rows),
    }


def add_motion_stats(dataroot: Path, version: str) -> dict[str, Any]:
    """Measure a written dataroot's motion and store :func:`motion_report` as the
    ``motion`` entry of its ``SYNTHETIC_STATS.json`` (atomic rewrite); returns the entry
    (``{"error": ...}`` when the dataroot does not convert, e.g. a split without entries)."""
    path = Path(dataroot) / STATS_FILE
    stats = json.loads(path.read_text())
    try:
        measured = dataroot_motion_stats(dataroot, version)
    except DataError as error:  # e.g. a prediction split with no entries: nothing to measure
        stats["motion"] = {"error": str(error)}
    else:
        stats["motion"] = motion_report(measured, real_motion_stats())
    atomic_write_bytes(path, (json.dumps(stats, indent=1) + "\n").encode())
    entry: dict[str, Any] = stats["motion"]
    return entry
