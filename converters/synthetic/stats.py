"""``SYNTHETIC_STATS.json``: what a written dataroot holds beside real trainval's figures.

:func:`dataroot_stats` (annotations per keyframe, track lengths, prediction entries,
category shares, lanes per km2, JSON sizes) and :func:`category_group`, the
:data:`~trajbench.converters.synthetic.config.REAL_TRAINVAL` group of a category.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from trajbench.converters.synthetic.config import REAL_TRAINVAL, SynthSummary
from trajbench.converters.synthetic.names import LOCATIONS
from trajbench.converters.synthetic.network import SynthMap


def category_group(name: str) -> str:
    """The REAL_TRAINVAL["category_group_shares"] key of a category name."""
    if name in ("vehicle.car", "vehicle.bicycle"):
        return name
    if name.startswith("vehicle."):
        return "other vehicles (truck, bus, trailer, construction, motorcycle, emergency)"
    if name.startswith("human.pedestrian."):
        return "human.pedestrian.*"
    return "movable_object.* / static_object.*"


def dataroot_stats(
    out: Path,
    version: str,
    maps: dict[str, SynthMap],
    summary: SynthSummary,
    per_category: dict[str, int],
    prediction_entries: int,
) -> dict[str, Any]:
    """Statistics of a written dataroot beside real trainval's (``SYNTHETIC_STATS.json``).

    annotations_per_keyframe = annotations / samples; mean_track_length = annotations /
    instances (keyframes an instance is annotated at); prediction entries = entries of
    prediction_scenes.json (each once, whatever splits its scene is in); category shares = annotations of
    the category / annotations; lanes (connectors) per km2 = lane (lane_connector)
    records / (canvas width * height / 1e6); JSON sizes in bytes as written.
    """
    total = max(summary.annotations, 1)
    groups: dict[str, float] = {}
    for name, count in per_category.items():
        key = category_group(name)
        groups[key] = groups.get(key, 0.0) + count / total
    map_stats = {}
    for loc, smap in maps.items():
        width, height, _ = LOCATIONS[loc]
        area_km2 = width * height / 1e6
        n_conn = sum(lane.is_connector for lane in smap.lanes)
        n_lane = len(smap.lanes) - n_conn
        map_stats[loc] = {
            "canvas_m": [width, height],
            "intersections": len(smap.intersections),
            "lanes": n_lane,
            "lane_connectors": n_conn,
            "lanes_per_km2": n_lane / area_km2,
            "connectors_per_km2": n_conn / area_km2,
            "json_bytes": (out / "maps" / "expansion" / f"{loc}.json").stat().st_size,
        }
    table_dir = out / version
    return {
        "density": summary.config.get("density"),
        "synthetic": {
            "scenes": summary.scenes,
            "keyframes": summary.samples,
            "annotations": summary.annotations,
            "instances": summary.instances,
            "annotations_per_keyframe": summary.annotations / max(summary.samples, 1),
            "prediction_entries": prediction_entries,
            "prediction_entries_per_keyframe": prediction_entries / max(summary.samples, 1),
            "mean_track_length_keyframes": summary.annotations / max(summary.instances, 1),
            "category_group_shares": dict(sorted(groups.items())),
            "category_shares": {
                name: count / total for name, count in sorted(per_category.items())
            },
            "maps": map_stats,
            "json_bytes": {
                path.name: path.stat().st_size for path in sorted(table_dir.glob("*.json"))
            },
        },
        "real_trainval": REAL_TRAINVAL,
    }
