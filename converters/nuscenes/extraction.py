"""Shard rows from the checked tables: one :func:`~trajbench.converters.common.build_sample` per entry.

The state the shard workers share (tables, split plans, chains, lane maps) is built
before the pool forks; :meth:`_Extraction.extract` turns one shard job into rows. Also
the value checks on the annotations a conversion reads (:func:`_check_finite`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from trajbench.converters.common import (
    COORDINATE_LIMIT,
    ConvertConfig,
    LaneMap,
    NeighborBatch,
    ShardJob,
    build_sample,
)
from trajbench.converters.nuscenes.split_plan import SplitPlan
from trajbench.converters.nuscenes.tables import NuScenesTables
from trajbench.core.errors import DataError

SOURCE = "nuscenes"


@dataclass
class _Extraction:
    """Read-only state the shard workers share (set up before the pool forks)."""

    tables: NuScenesTables
    plans: dict[str, SplitPlan]
    lane_maps: dict[str, LaneMap]
    history: np.ndarray  # [N, H] per annotation (valid only for used annotations)
    ann_type: np.ndarray  # [N] agent type of each annotation's instance
    sample_anns: np.ndarray  # annotation indices sorted by sample
    sample_bounds: np.ndarray  # [S + 1] slice of sample_anns per sample
    futures: dict[str, dict[str, np.ndarray]]  # split -> scene -> [n, F] indices
    config: ConvertConfig
    source_label: str

    def extract(self, job: ShardJob) -> list[dict[str, Any]]:
        rows = []
        for scene_name in job.scenes:
            ids, anns = self.plans[job.split].entries[scene_name]
            futures = self.futures[job.split][scene_name]
            for sample_id, ann, future in zip(ids, anns.tolist(), futures, strict=True):
                rows.append(self.row(job.split, scene_name, sample_id, ann, future))
        return rows

    def row(
        self, split: str, scene_name: str, sample_id: str, ann: int, future: np.ndarray
    ) -> dict[str, Any]:
        t = self.tables
        xy = t.ann_xy
        hist = self.history[ann]
        hist_mask = hist >= 0
        target_history = np.where(hist_mask[:, None], xy[np.maximum(hist, 0)], 0.0)
        fut_mask = future >= 0
        target_future = np.where(fut_mask[:, None], xy[np.maximum(future, 0)], 0.0)
        sample = int(t.ann_sample[ann])
        instance = int(t.ann_instance[ann])
        others = self.sample_anns[self.sample_bounds[sample] : self.sample_bounds[sample + 1]]
        others = others[(self.ann_type[others] >= 0) & (t.ann_instance[others] != instance)]
        # a cheap pre-cut with a margin; build_sample applies the exact radius rule
        distance = np.linalg.norm(xy[others] - xy[ann], axis=1)
        others = others[distance <= self.config.neighbor_radius + 1.0]
        nb_hist = self.history[others]
        nb_mask = nb_hist >= 0
        nb_xy = np.where(nb_mask[..., None], xy[np.maximum(nb_hist, 0)], 0.0)
        tokens = t.instance_token
        neighbors = NeighborBatch(
            [tokens[i] for i in t.ann_instance[others].tolist()],
            self.ann_type[others],
            nb_xy,
            nb_mask,
        )
        location = t.scene_location[t.scene_index[scene_name]]
        row = build_sample(
            sample_id=sample_id,
            split=split,
            source=SOURCE,
            scene_name=scene_name,
            location=location,
            instance_token=t.instance_token[instance],
            sample_token=t.sample_token[sample],
            timestamp=int(t.sample_time[sample]),
            target_type=int(self.ann_type[ann]),
            target_yaw=float(t.ann_yaw[ann]),
            target_history=target_history,
            target_history_mask=hist_mask,
            target_future=target_future,
            target_future_mask=fut_mask,
            neighbors=neighbors,
            lane_map=self.lane_maps[location],
            config=self.config,
            where=f"{self.source_label}: {scene_name}",
        )
        if t.ann_size is not None:
            # the boxes at the keyframe: length, width of the target and of each neighbour
            annotation_of = dict(zip(neighbors.instance_token, others.tolist(), strict=True))
            kept = [annotation_of[token] for token in row["neighbor_id"]]
            row["target_size"] = t.ann_size[ann].astype(np.float32)
            row["neighbor_size"] = t.ann_size[kept].astype(np.float32).reshape(len(kept), 2)
        return row


def _size_of(tables: NuScenesTables, a: int) -> list[float] | None:
    return None if tables.ann_size is None else tables.ann_size[a].tolist()


QUATERNION_TOLERANCE = 1e-2  # |norm - 1| a rotation quaternion may have (rounded files)


def _check_finite(tables: NuScenesTables, used: np.ndarray) -> None:
    """The used annotations' translations and quaternions: finite, in range, unit norm.

    ``|x|, |y| <= COORDINATE_LIMIT`` (see :mod:`trajbench.converters.common`) and
    ``| ||q|| - 1 | <= QUATERNION_TOLERANCE``: an infinite or zero quaternion has no heading.
    """
    norm = tables.ann_quat_norm
    finite = np.isfinite(tables.ann_xy[used]).all(axis=1) & np.isfinite(tables.ann_yaw[used])
    if tables.ann_size is not None:
        finite &= (np.isfinite(tables.ann_size[used]) & (tables.ann_size[used] >= 0)).all(axis=1)
    if norm is not None:
        finite &= np.isfinite(norm[used])
    bad = used[~finite]
    where = tables.table("sample_annotation")
    if len(bad):
        a = int(bad[0])
        raise DataError(
            f"{where}: record {a} (token {tables.ann_token[a]!r}): "
            f"non-finite translation or rotation, or a size that is not finite and >= 0 "
            f"(x, y = {tables.ann_xy[a].tolist()}, yaw = {tables.ann_yaw[a]}, "
            f"length, width = {_size_of(tables, a)})"
        )
    far = used[np.abs(tables.ann_xy[used]).max(axis=1, initial=0.0) > COORDINATE_LIMIT]
    if len(far):
        a = int(far[0])
        raise DataError(
            f"{where}: record {a} (token {tables.ann_token[a]!r}): translation "
            f"(x, y = {tables.ann_xy[a].tolist()}) outside the supported range |x|, |y| <= "
            f"{COORDINATE_LIMIT:.0f} m"
        )
    if norm is not None:
        off = used[np.abs(norm[used] - 1.0) > QUATERNION_TOLERANCE]
        if len(off):
            a = int(off[0])
            raise DataError(
                f"{where}: record {a} (token {tables.ann_token[a]!r}): rotation quaternion has "
                f"norm {float(norm[a]):.6g}, expected a unit quaternion (|norm - 1| <= "
                f"{QUATERNION_TOLERANCE}); the heading is undefined"
            )
