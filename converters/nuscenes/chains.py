"""Past and future of an annotation: the devkit's walk along ``prev`` / ``next``.

Past and future (the devkit's ``PredictHelper`` rule)
-----------------------------------------------------
From the current annotation, follow ``prev`` (past) or ``next`` (future) one record at a
time; with ``dt = |t_record - t_now| / 1e6`` seconds, a record is kept when
``dt < seconds + 0.15``, the walk stops after the first record with
``dt > seconds + 0.15`` or once ``2 * seconds`` records are kept. Past: 2 s (<= 4
records), future: 6 s (<= 12 records). The past is stored oldest first with the current
position last on the 5-step grid (kept record i, most recent first, goes to slot
``H - 2 - i``; missing slots are masked); the future fills slots ``0 .. n-1``.
Neighbours are the other annotations of the same sample whose category is an agent
type, with their own pasts taken the same way. Headings come from the annotation
quaternion (:func:`trajbench.converters.geometry.yaw_from_quaternion`).
"""

from __future__ import annotations

import numpy as np

from trajbench import schema
from trajbench.converters.nuscenes.tables import NuScenesTables

BUFFER_SECONDS = 0.15  # the devkit's tolerance on the time window
PAST_SECONDS = 2.0
FUTURE_SECONDS = 6.0
KEYFRAME_HZ = 2  # records per second the devkit expects


def follow_chain(
    start: np.ndarray, pointer: np.ndarray, record_time: np.ndarray, seconds: float
) -> np.ndarray:
    """The devkit's past/future walk for many start annotations at once.

    Returns [M, 2 * seconds] record indices in walk order (nearest in time first), -1
    after the last kept record. A step moves every still-walking row one record along
    ``pointer``; with ``dt = |t_record - t_start| / 1e6``, the record is kept when
    ``dt < seconds + 0.15``; a row stops at the end of its chain, once ``dt >
    seconds + 0.15``, or with ``2 * seconds`` records kept.
    """
    limit = seconds + BUFFER_SECONDS
    wanted = int(KEYFRAME_HZ * seconds)
    start = np.asarray(start, dtype=np.int64)
    out = np.full((len(start), wanted), -1, dtype=np.int64)
    if wanted == 0 or len(start) == 0:
        return out
    t0 = record_time[start]
    kept = np.zeros(len(start), dtype=np.int64)
    current = start.copy()
    walking = np.ones(len(start), dtype=bool)
    # dt == limit exactly keeps walking without keeping the record; the cap only guards
    # against a chain that loops at exactly that distance
    for _ in range(10 * wanted):
        if not walking.any():
            break
        rows = np.flatnonzero(walking)
        step = pointer[current[rows]]
        ended = step < 0
        walking[rows[ended]] = False
        rows, step = rows[~ended], step[~ended]
        elapsed = np.abs(record_time[step] - t0[rows]) / 1e6
        keep = elapsed < limit
        out[rows[keep], kept[rows[keep]]] = step[keep]
        kept[rows[keep]] += 1
        current[rows] = step
        walking[rows[(elapsed > limit) | (kept[rows] >= wanted)]] = False
    return out


def history_indices(
    start: np.ndarray, tables: NuScenesTables, record_time: np.ndarray
) -> np.ndarray:
    """[M, H] annotation indices on the history grid: oldest first, current last, -1 masked."""
    past = follow_chain(start, tables.ann_prev, record_time, PAST_SECONDS)  # most recent first
    h = schema.HISTORY_STEPS
    grid = np.full((len(start), h), -1, dtype=np.int64)
    grid[:, h - 1] = start
    count = min(past.shape[1], h - 1)
    grid[:, h - 1 - count : h - 1] = past[:, :count][:, ::-1]
    return grid
