"""One AV2 scenario Parquet file -> arrays on the 110-step grid, checked.

The file (``scenario_<id>.parquet``) holds one row per track and timestep (``track_id``,
``object_type``, ``object_category``, ``timestep``, ``position_x/y``, ``heading``,
``velocity_x/y``, ``observed``) and the scenario's fields repeated on every row
(``scenario_id``, ``focal_track_id``, ``city``, ``start_timestamp``, ``end_timestamp``,
``num_timestamps``). It is read with pyarrow, column by column, into arrays indexed
[track, timestep]; tracks in ``track_id`` order (as av2's loader groups them).

Refused, each a :class:`DataError` naming the file and the record: a scenario id that
differs from the folder's, ``num_timestamps`` or a timestep outside 110 steps, a
repeated (track, timestep), NaN / infinite positions, no focal track, and a focal
track with fewer than 50 observed steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from trajbench.core.errors import DataError

TOTAL_STEPS = 110
OBSERVED_STEPS = 50  # the 50th (index 49) is the current step
CURRENT_STEP = OBSERVED_STEPS - 1

_COLUMNS = (
    "track_id",
    "object_type",
    "object_category",
    "timestep",
    "position_x",
    "position_y",
    "heading",
    "velocity_x",
    "velocity_y",
    "observed",
    "scenario_id",
    "focal_track_id",
    "city",
    "start_timestamp",
    "end_timestamp",
    "num_timestamps",
)


@dataclass
class Av2Scenario:
    """A scenario's tracks on the 110-step grid (city frame, metres, radians, m/s).

    ``present`` [T, 110] where a track has a state; ``observed`` [T, 110] where that
    state is observed (the history); ``position`` / ``velocity`` [T, 110, 2] and
    ``heading`` [T, 110] (0 where absent); ``timestamps_ns`` [110] as av2 interpolates
    them, ``linspace(start, end, 110)``.
    """

    scenario_id: str
    city: str
    focal_index: int
    track_ids: list[str]
    object_types: list[str]
    categories: np.ndarray
    present: np.ndarray
    observed: np.ndarray
    position: np.ndarray
    heading: np.ndarray
    velocity: np.ndarray
    timestamps_ns: np.ndarray


def _single(table: pa.Table, name: str, path: Path) -> object:
    values = table.column(name).unique()
    if len(values) != 1:
        raise DataError(f"{path}: column {name} holds {len(values)} values, expected one")
    return values[0].as_py()


def read_scenario(path: Path, folder_id: str) -> Av2Scenario:
    """The checked scenario of ``path`` (see the module docstring); ``folder_id`` is the
    scenario folder's name, which the file's ``scenario_id`` must equal."""
    try:
        table = pq.read_table(path, columns=list(_COLUMNS))
    except (pa.ArrowException, OSError, ValueError) as error:
        raise DataError(f"{path}: not a readable AV2 scenario ({error})") from None
    if table.num_rows == 0:
        raise DataError(f"{path}: no track states")
    scenario_id = str(_single(table, "scenario_id", path))
    if scenario_id != folder_id:
        raise DataError(
            f"{path}: scenario_id {scenario_id!r} differs from its folder's {folder_id!r}"
        )
    steps = int(_single(table, "num_timestamps", path))  # type: ignore[call-overload]
    if steps != TOTAL_STEPS:
        raise DataError(f"{path}: scenario {scenario_id}: {steps} timesteps, AV2 has {TOTAL_STEPS}")
    timestep = table.column("timestep").to_numpy().astype(np.int64)
    track_text = table.column("track_id").to_numpy(zero_copy_only=False).astype(str)
    bad_step = (timestep < 0) | (timestep >= TOTAL_STEPS)
    if bad_step.any():
        row = int(np.flatnonzero(bad_step)[0])
        raise DataError(
            f"{path}: track {track_text[row]}: timestep {timestep[row]} outside 0..{TOTAL_STEPS - 1}"
        )
    x = table.column("position_x").to_numpy().astype(np.float64)
    y = table.column("position_y").to_numpy().astype(np.float64)
    finite = np.isfinite(x) & np.isfinite(y)
    if not finite.all():
        row = int(np.flatnonzero(~finite)[0])
        raise DataError(
            f"{path}: track {track_text[row]} timestep {timestep[row]}: non-finite position"
        )
    track_ids, track_index = np.unique(track_text, return_inverse=True)
    count = len(track_ids)
    flat = track_index * TOTAL_STEPS + timestep
    if len(np.unique(flat)) != len(flat):
        order = np.argsort(flat, kind="stable")
        dup = order[np.flatnonzero(np.diff(flat[order]) == 0)[0] + 1]
        raise DataError(f"{path}: track {track_text[dup]} timestep {timestep[dup]}: repeated state")
    focal = str(_single(table, "focal_track_id", path))
    where = np.flatnonzero(track_ids == focal)
    if len(where) == 0:
        raise DataError(f"{path}: scenario {scenario_id}: no focal track ({focal!r} has no states)")
    focal_index = int(where[0])

    def grid(values: np.ndarray, dtype: type, width: int = 0) -> np.ndarray:
        shape = (count, TOTAL_STEPS, width) if width else (count, TOTAL_STEPS)
        out: np.ndarray = np.zeros(shape, dtype=dtype)
        out.reshape(count * TOTAL_STEPS, *shape[2:])[flat] = values
        return out

    present = grid(np.ones(len(flat), bool), bool)
    observed = grid(table.column("observed").to_numpy(zero_copy_only=False).astype(bool), bool)
    observed &= present
    seen = int(observed[focal_index, :OBSERVED_STEPS].sum())
    if seen < OBSERVED_STEPS:
        raise DataError(
            f"{path}: scenario {scenario_id}: focal track {focal} has {seen} observed steps "
            f"of the {OBSERVED_STEPS} AV2 requires"
        )
    rows_of_track = np.zeros(count, dtype=np.int64)
    rows_of_track[track_index[::-1]] = np.arange(len(track_index))[::-1]
    object_type = table.column("object_type").to_numpy(zero_copy_only=False).astype(str)
    category = table.column("object_category").to_numpy().astype(np.int64)
    start = int(_single(table, "start_timestamp", path))  # type: ignore[call-overload]
    end = int(_single(table, "end_timestamp", path))  # type: ignore[call-overload]
    return Av2Scenario(
        scenario_id=scenario_id,
        city=str(_single(table, "city", path)),
        focal_index=focal_index,
        track_ids=[str(t) for t in track_ids],
        object_types=[str(object_type[r]) for r in rows_of_track],
        categories=category[rows_of_track].astype(np.int8),
        present=present,
        observed=observed,
        position=grid(np.stack([x, y], axis=1), np.float64, 2),
        heading=grid(table.column("heading").to_numpy().astype(np.float64), np.float64),
        velocity=grid(
            np.stack(
                [
                    table.column("velocity_x").to_numpy().astype(np.float64),
                    table.column("velocity_y").to_numpy().astype(np.float64),
                ],
                axis=1,
            ),
            np.float64,
            2,
        ),
        timestamps_ns=np.linspace(start, end, num=TOTAL_STEPS),
    )
