"""The off-road rate of an evaluation and its floor: the fraction of predicted modes, and
of ground-truth futures, not entirely inside ``maps/<location>.drivable.wkb``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from trajbench.core.arrays import NDArrayAny
from trajbench.core.errors import DataError
from trajbench.data import ShardDataset
from trajbench.eval.evaluation.predict import global_trajectories, targets
from trajbench.eval.metrics import offroad_rate


def _hold_last_valid(future: NDArrayAny, mask: NDArrayAny) -> NDArrayAny:
    """Invalid steps replaced by the nearest earlier valid point (the first valid one
    before it), so that a path through [F] points follows the valid points only."""
    steps = np.arange(mask.shape[1])
    last = np.maximum.accumulate(np.where(mask, steps, -1), axis=1)
    first = np.argmax(mask, axis=1)
    index = np.where(last >= 0, last, first[:, None])
    return np.take_along_axis(future, index[:, :, None], axis=1)


def offroad_summary(
    root: Path, dataset: ShardDataset, global_traj: NDArrayAny
) -> tuple[dict[str, Any], NDArrayAny | None, NDArrayAny | None]:
    """(summary, per-sample predicted off-road [N], per-sample ground-truth off-road [N]).

    Predicted: :func:`trajbench.eval.metrics.offroad_rate`, the fraction of a sample's K modes
    not entirely inside ``maps/<its location>.drivable.wkb``. Floor: the same check on the
    ground-truth future (valid steps only), 1.0 when the true path leaves the area.
    The summary has ``offroad_rate`` / ``offroad_floor`` (means over samples) and their
    ``_per_location`` means; without a map for every location, ``offroad_rate`` is None
    with an ``offroad_note`` saying why, and both arrays are None.
    """
    locations = [str(s["location"]) for s in dataset.samples]
    names = sorted(set(locations))
    missing = [loc for loc in names if not (root / "maps" / f"{loc}.drivable.wkb").is_file()]
    if missing:
        return (
            {
                "offroad_rate": None,
                "offroad_floor": None,
                "offroad_note": f"not available: no drivable-area map for {missing} in {root / 'maps'}",
            },
            None,
            None,
        )
    from shapely import wkb

    geometries = {}
    for loc in names:
        path = root / "maps" / f"{loc}.drivable.wkb"
        try:
            geometries[loc] = wkb.loads(path.read_bytes())
        except Exception as error:  # a foreign or truncated file: name it
            raise DataError(f"{path}: not a readable WKB geometry ({error})") from None
    predicted = np.asarray(offroad_rate(global_traj, geometries, locations=locations), np.float64)
    future, mask = targets(dataset)
    truth = global_trajectories(dataset, _hold_last_valid(future, mask)[:, None])
    floor = np.asarray(offroad_rate(truth, geometries, locations=locations), np.float64)
    where = np.array(locations)
    summary = {
        "offroad_rate": float(predicted.mean()),
        "offroad_rate_per_location": {loc: float(predicted[where == loc].mean()) for loc in names},
        "offroad_floor": float(floor.mean()),
        "offroad_floor_per_location": {loc: float(floor[where == loc].mean()) for loc in names},
        "offroad_floor_note": (
            "offroad_floor: fraction of ground-truth futures not entirely inside the "
            "drivable area (an incomplete map makes true paths 'off-road' too)"
        ),
        "offroad_maps": {loc: str(root / "maps" / f"{loc}.drivable.wkb") for loc in names},
    }
    return summary, predicted, floor
