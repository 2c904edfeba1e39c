"""The drivable area of a scenario, for the off-road metric (package docstring, Map)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import shapely

from trajbench.converters.common import check_coordinates
from trajbench.converters.scenarionet.lanes import LaneRecord
from trajbench.converters.scenarionet.scenario import _array

DEFAULT_LANE_HALF_WIDTH = 1.75  # metres, only for lanes with neither polygon nor width
OUTLINE_PREFIX = "boundary_"  # ScenarioNet's nuScenes converter: drivable-area outline rings


def _valid_polygon(points: np.ndarray) -> shapely.Geometry:
    polygon = shapely.Polygon(points)
    return polygon if polygon.is_valid else shapely.make_valid(polygon)


def fill_rings_even_odd(rings: Sequence[np.ndarray]) -> shapely.Geometry:
    """The area inside an odd number of the given closed rings (outer rings minus holes).

    The rings are the boundary of a polygon set (they do not cross), so the faces of
    their arrangement (``polygonize``) are inside iff an odd number of rings contain them.
    """
    if not rings:
        return shapely.MultiPolygon()
    lines = [shapely.LineString(r) for r in rings]
    shells = [shapely.Polygon(r) for r in rings]
    faces = list(shapely.get_parts(shapely.polygonize(lines)))
    if not faces:
        return shapely.MultiPolygon()
    tree = shapely.STRtree(shells)
    probes = [shapely.point_on_surface(face) for face in faces]
    probe_index, _ = tree.query(probes, predicate="within")
    depth = np.bincount(probe_index, minlength=len(faces))
    inside = [face for face, d in zip(faces, depth, strict=True) if d % 2 == 1]
    return shapely.union_all(inside) if inside else shapely.MultiPolygon()


def scenario_drivable_area(
    map_features: Mapping[str, Any], lanes: Sequence[LaneRecord], where: str
) -> tuple[shapely.Geometry, str]:
    """Drivable area of one scenario (global metres) and the method used (module doc)."""
    parts: list[shapely.Geometry] = []
    methods = []
    polygons = [_valid_polygon(lane.polygon) for lane in lanes if lane.polygon is not None]
    if polygons:
        parts.append(shapely.union_all(polygons))
        methods.append("lane polygons")
    rings = []
    for token in sorted(map_features):
        if not token.startswith(OUTLINE_PREFIX):
            continue
        record = map_features[token]
        if not isinstance(record, dict) or record.get("polyline") is None:
            continue
        ring = _array(record["polyline"], f"{where}: map feature {token}: polyline", 2, min_cols=2)[
            :, :2
        ]
        if len(ring) >= 4 and np.allclose(ring[0], ring[-1]) and np.all(np.isfinite(ring)):
            check_coordinates(ring, f"{where}: map feature {token}: polyline")
            rings.append(ring)
    if rings:
        parts.append(fill_rings_even_odd(rings))
        methods.append("drivable outline")
    if not parts:
        corridors = [
            shapely.LineString(lane.points).buffer(lane.half_width or DEFAULT_LANE_HALF_WIDTH)
            for lane in lanes
            if len(lane.points) >= 2
        ]
        if corridors:
            parts.append(shapely.union_all(corridors))
            methods.append("buffered centrelines")
    if not parts:
        return shapely.MultiPolygon(), "none"
    return shapely.union_all(parts), " + ".join(methods)
