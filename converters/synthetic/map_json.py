"""Map expansion v1.3 JSON of a road network (the layers the devkit's NuScenesMap reads).

:func:`_map_json` writes, for a :class:`~trajbench.converters.synthetic.network.SynthMap`, the
polygons, lines and nodes of every road segment, road block, lane, walkway, ped
crossing, stop line, traffic light and lane connector, the ``arcline_path_3`` records
of every lane and connector, and their connectivity; :class:`_MapWriter` collects the
records.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from trajbench.converters.synthetic.network import (
    CHAMFER,
    CROSSING_DEPTH,
    SIDEWALK,
    Intersection,
    SynthMap,
    _Tokens,
)
from trajbench.converters.synthetic.paths import _rot, arclines, outline_stations, sample_path


class _MapWriter:
    """Collects map-expansion records, creating node/line/polygon records as needed."""

    def __init__(self, token: _Tokens) -> None:
        self.token = token
        self.layers: dict[str, list[dict[str, Any]]] = {
            name: []
            for name in (
                "polygon",
                "line",
                "node",
                "drivable_area",
                "road_segment",
                "road_block",
                "lane",
                "ped_crossing",
                "walkway",
                "stop_line",
                "carpark_area",
                "road_divider",
                "lane_divider",
                "traffic_light",
                "lane_connector",
            )
        }

    def nodes(self, xy: np.ndarray) -> list[str]:
        pts = np.round(np.asarray(xy, dtype=float).reshape(-1, 2), 4).tolist()
        out = [self.token() for _ in pts]
        self.layers["node"].extend(
            {"token": t, "x": x, "y": y} for t, (x, y) in zip(out, pts, strict=True)
        )
        return out

    def line(self, node_tokens: list[str]) -> str:
        t = self.token()
        self.layers["line"].append({"token": t, "node_tokens": list(node_tokens)})
        return t

    def polygon(self, exterior: list[str]) -> str:
        t = self.token()
        self.layers["polygon"].append(
            {"token": t, "exterior_node_tokens": list(exterior), "holes": []}
        )
        return t

    def add(self, layer: str, **fields: Any) -> str:
        t = self.token()
        self.layers[layer].append({"token": t, **fields})
        return t


def _offset_line(ref: np.ndarray, d: float) -> np.ndarray:
    """Points at lateral offset d (left positive) of reference poses (N, 3)."""
    return ref[:, :2] + d * np.stack([-np.sin(ref[:, 2]), np.cos(ref[:, 2])], axis=1)


def _map_json(smap: SynthMap, token: _Tokens, width: float, height: float) -> dict[str, Any]:
    """Map expansion v1.3 layers of a road network."""
    w = _MapWriter(token)
    side = smap.traffic_side
    road_block_of: dict[tuple[int, int], str] = {}
    for rid, road in enumerate(smap.roads):
        st = outline_stations(road.pieces)
        rx, ry, ryaw = sample_path(road.start, road.pieces, st)
        ref = np.stack([rx, ry, ryaw], axis=1)
        n, lw, hw = road.n_lanes, road.lane_width, road.half_width
        # Lane boundary lines keyed by their offset in lane widths (0 = centre line);
        # the curbs are at +-hw (outside the parking shoulders), the walkways beyond them.
        lines: dict[float, list[str]] = {}
        for j in range(-n, n + 1):
            lines[float(j)] = w.nodes(_offset_line(ref, j * lw))
        edge_l, edge_r = w.nodes(_offset_line(ref, hw)), w.nodes(_offset_line(ref, -hw))
        walk_l, walk_r = (
            w.nodes(_offset_line(ref, hw + SIDEWALK)),
            w.nodes(_offset_line(ref, -hw - SIDEWALK)),
        )
        seg_poly = w.polygon(edge_l + edge_r[::-1])
        drivable = w.add("drivable_area", polygon_tokens=[seg_poly])
        segment = w.add(
            "road_segment",
            polygon_token=seg_poly,
            is_intersection=False,
            drivable_area_token=drivable,
        )
        w.add("walkway", polygon_token=w.polygon(walk_l + edge_l[::-1]))
        w.add("walkway", polygon_token=w.polygon(edge_r + walk_r[::-1]))
        w.add("road_divider", line_token=w.line(lines[0.0]), road_segment_token=segment)
        for j in range(1, n):
            for sgn in (1.0, -1.0):
                nodes = lines[sgn * j]
                w.add(
                    "lane_divider",
                    line_token=w.line(nodes),
                    lane_divider_segments=[
                        {"node_token": t, "segment_type": "DOUBLE_DASHED_WHITE"} for t in nodes
                    ],
                )
        for direction in (1, -1):
            near_side = direction * side  # sign of the offsets of this direction's lanes
            outer = edge_l if near_side > 0 else edge_r
            block_nodes = lines[0.0] + outer[::-1] if near_side > 0 else outer + lines[0.0][::-1]
            # indices of the reference stations where this direction starts and ends
            first, last = (0, -1) if direction == 1 else (-1, 0)
            block = w.add(
                "road_block",
                polygon_token=w.polygon(block_nodes),
                from_edge_line_token=w.line([lines[0.0][first], outer[first]]),
                to_edge_line_token=w.line([lines[0.0][last], outer[last]]),
                road_segment_token=segment,
            )
            road_block_of[(rid, direction)] = block
            lane_ids = road.fwd if direction == 1 else road.bwd
            for k, lid in enumerate(lane_ids):
                inner_nodes, outer_nodes = (
                    lines[float(near_side * k)],
                    lines[float(near_side * (k + 1))],
                )
                # Polygon: boundary with the larger offset first (counter-clockwise seen along +ref).
                hi, lo = (outer_nodes, inner_nodes) if near_side > 0 else (inner_nodes, outer_nodes)
                exterior = lo + hi[::-1]
                if direction == 1:
                    left, right = hi, lo
                    from_edge, to_edge = [lo[0], hi[0]], [lo[-1], hi[-1]]
                else:
                    left, right = lo, hi
                    from_edge, to_edge = [hi[-1], lo[-1]], [hi[0], lo[0]]

                def seg_type(
                    nodes: list[str],
                    centre: list[str] = lines[0.0],
                    curb: list[str] = lines[float(near_side * n)],
                ) -> str:
                    if nodes is centre:
                        return "DOUBLE_SOLID_YELLOW" if not smap.left_hand else "SINGLE_SOLID_WHITE"
                    if nodes is curb:
                        return "NIL"
                    return "DOUBLE_DASHED_WHITE"

                lane = smap.lanes[lid]
                poly = w.polygon(exterior)
                w.layers["lane"].append(
                    {
                        "token": lane.token,
                        "polygon_token": poly,
                        "lane_type": "CAR",
                        "from_edge_line_token": w.line(from_edge),
                        "to_edge_line_token": w.line(to_edge),
                        "left_lane_divider_segments": [
                            {"node_token": t, "segment_type": seg_type(left)}
                            for t in (left if direction == 1 else left[::-1])
                        ],
                        "right_lane_divider_segments": [
                            {"node_token": t, "segment_type": seg_type(right)}
                            for t in (right if direction == 1 else right[::-1])
                        ],
                    }
                )

    for xi, x in enumerate(smap.intersections):

        def g(arm: int, xi_: float, eta: float, x: Intersection = x) -> tuple[float, float]:
            return x.to_global(arm, xi_, eta)

        outline: list[tuple[float, float]] = []
        for arm in range(4):
            nxt = (arm + 1) % 4
            hw, hw_next = x.street_hw[arm], x.street_hw[nxt]
            if arm in x.arms:
                outline += [g(arm, x.mouth[arm], -hw), g(arm, x.mouth[arm], hw)]
            if arm in x.arms and nxt in x.arms:
                outline += [g(arm, hw_next + CHAMFER, hw), g(arm, hw_next, hw + CHAMFER)]
        poly = w.polygon(w.nodes(np.array(outline)))
        drivable = w.add("drivable_area", polygon_tokens=[poly])
        segment = w.add(
            "road_segment", polygon_token=poly, is_intersection=True, drivable_area_token=drivable
        )
        for arm in range(4):
            nxt = (arm + 1) % 4
            hw, hw_next = x.street_hw[arm], x.street_hw[nxt]
            if arm in x.arms and nxt in x.arms:
                corner = [
                    g(arm, hw_next, hw + CHAMFER),
                    g(arm, hw_next + CHAMFER, hw),
                    g(arm, x.mouth[arm], hw),
                    g(arm, x.mouth[arm], x.mouth[nxt]),
                    g(arm, hw_next, x.mouth[nxt]),
                ]
                w.add("walkway", polygon_token=w.polygon(w.nodes(np.array(corner))))
            if arm not in x.arms:  # the straight side of a T: one strip of walkway
                prv = (arm + 3) % 4
                hw_t = x.street_hw[nxt]
                strip = [
                    g(arm, hw_t, -x.mouth[prv]),
                    g(arm, x.mouth[arm], -x.mouth[prv]),
                    g(arm, x.mouth[arm], x.mouth[nxt]),
                    g(arm, hw_t, x.mouth[nxt]),
                ]
                w.add("walkway", polygon_token=w.polygon(w.nodes(np.array(strip))))
                continue
            m = x.mouth[arm]
            crossing = w.add(
                "ped_crossing",
                road_segment_token=segment,
                polygon_token=w.polygon(
                    w.nodes(
                        np.array(
                            [
                                g(arm, m - CROSSING_DEPTH, -hw),
                                g(arm, m, -hw),
                                g(arm, m, hw),
                                g(arm, m - CROSSING_DEPTH, hw),
                            ]
                        )
                    )
                ),
            )
            incoming = x.incoming.get(arm, [])
            if not incoming:
                continue
            nrm = _rot(x.yaw + arm * math.pi / 2)[1]
            etas = [float((smap.lanes[lid].xy[-1] - x.center) @ nrm) for lid in incoming]
            half = max(smap.roads[smap.lanes[lid].road].lane_width for lid in incoming) / 2
            lo_eta, hi_eta = min(etas) - half, max(etas) + half
            curb_eta = hi_eta if abs(hi_eta) > abs(lo_eta) else lo_eta
            light_nodes = w.nodes(
                np.array(
                    [
                        g(arm, m + 1.0, curb_eta),
                        g(arm, m + 1.0, curb_eta + math.copysign(0.6, curb_eta)),
                    ]
                )
            )
            rid = x.arms[arm]
            from_block = road_block_of[
                (
                    rid,
                    -1 if smap.roads[rid].from_int == xi and smap.roads[rid].from_arm == arm else 1,
                )
            ]
            light = w.add(
                "traffic_light",
                line_token=w.line(light_nodes),
                traffic_light_type="VERTICAL",
                from_road_block_token=from_block,
                items=[
                    {
                        "color": color,
                        "shape": "CIRCLE",
                        "rel_pos": {
                            "tx": 0.0,
                            "ty": 0.0,
                            "tz": 0.5 + 0.3 * i,
                            "rx": 0.0,
                            "ry": 0.0,
                            "rz": 0.0,
                        },
                        "to_road_block_tokens": [],
                    }
                    for i, color in enumerate(("GREEN", "YELLOW", "RED"))
                ],
                pose={
                    "tx": g(arm, m + 1.0, curb_eta)[0],
                    "ty": g(arm, m + 1.0, curb_eta)[1],
                    "tz": 3.0,
                    "rx": 0.0,
                    "ry": 0.0,
                    "rz": round(x.yaw + arm * math.pi / 2 + math.pi, 6),
                },
            )
            w.add(
                "stop_line",
                stop_line_type="TRAFFIC_LIGHT",
                ped_crossing_tokens=[crossing],
                traffic_light_tokens=[light],
                road_block_token=from_block,
                polygon_token=w.polygon(
                    w.nodes(
                        np.array(
                            [
                                g(arm, m, lo_eta),
                                g(arm, m + 1.5, lo_eta),
                                g(arm, m + 1.5, hi_eta),
                                g(arm, m, hi_eta),
                            ]
                        )
                    )
                ),
            )

    for lane in smap.lanes:
        if not lane.is_connector:
            continue
        st = outline_stations(lane.pieces)
        cx, cy, cyaw = sample_path(lane.start, lane.pieces, st)
        ref = np.stack([cx, cy, cyaw], axis=1)
        half = smap.roads[smap.lanes[lane.incoming[0]].road].lane_width / 2
        left, right = w.nodes(_offset_line(ref, half)), w.nodes(_offset_line(ref, -half))
        poly = w.polygon(right + left[::-1])
        w.layers["lane_connector"].append({"token": lane.token, "polygon_token": poly})

    out: dict[str, Any] = {"version": "1.3", "canvas_edge": [width, height]}
    out.update(w.layers)
    out["arcline_path_3"] = {lane.token: arclines(lane.start, lane.pieces) for lane in smap.lanes}
    out["connectivity"] = {
        lane.token: {
            "incoming": [smap.lanes[i].token for i in lane.incoming],
            "outgoing": [smap.lanes[i].token for i in lane.outgoing],
        }
        for lane in smap.lanes
    }
    xs = np.array([nd["x"] for nd in out["node"]])
    ys = np.array([nd["y"] for nd in out["node"]])
    if xs.min() < 0 or ys.min() < 0 or xs.max() > width or ys.max() > height:
        raise ValueError(
            f"{smap.location}: road network leaves the map canvas {width} x {height} m"
        )
    return out
