"""Building the road network of one location from a seed (:func:`build_map`).

A jittered grid of signalised intersections, rotated by up to GRID_YAW_MAX, joined by two-way
streets (straight or with an S-bend, :func:`_s_bend`), stubs to the canvas edge, and
straight / near-turn / far-turn lane connectors at every intersection
(:func:`_connector`). The map JSON is written at the end (:mod:`~trajbench.converters.synthetic.map_json`).
"""

from __future__ import annotations

import math

import numpy as np

from trajbench.converters.synthetic.map_json import _map_json
from trajbench.converters.synthetic.names import LOCATIONS
from trajbench.converters.synthetic.network import (
    DENSE_STEP,
    MOUTH_MARGIN,
    SHOULDER,
    Intersection,
    Lane,
    Road,
    SynthMap,
    _Tokens,
)
from trajbench.converters.synthetic.paths import (
    Piece,
    Pose,
    _rot,
    dense_stations,
    offset_pieces,
    path_end,
    path_length,
    reverse_pieces,
    sample_path,
)
from trajbench.core.geometry import wrap_angle


def _s_bend(distance: float, lateral: float, rng: np.random.Generator) -> list[Piece]:
    """Straight, two opposite arcs of one radius, straight: forward ``distance``, left ``lateral``.

    With bend length D_b and angle a = 2 atan(h / D_b), radius R = D_b / (2 sin a):
    forward 2 R sin a = D_b, lateral 2 R (1 - cos a) = D_b tan(a / 2) = h.
    """
    if abs(lateral) < 1e-6:
        return [Piece(0, 0.0, distance)]
    lo, hi = max(40.0, 3.0 * abs(lateral)), distance - 50.0
    if hi < 2.2 * abs(lateral):  # would need a bend sharper than 2 atan(1 / 2.2) = 49 deg
        raise ValueError(f"S-bend of {lateral:.1f} m does not fit in {distance:.1f} m")
    bend = float(rng.uniform(lo, hi)) if hi > lo else hi
    lead = float(rng.uniform(0.25, 0.75)) * (distance - bend)
    angle = 2.0 * math.atan(abs(lateral) / bend)
    radius = bend / (2.0 * math.sin(angle))
    turn = 1 if lateral > 0 else -1
    return [
        Piece(0, 0.0, lead),
        Piece(turn, radius, radius * angle),
        Piece(-turn, radius, radius * angle),
        Piece(0, 0.0, distance - bend - lead),
    ]


CITY_SPACING = (120.0, 150.0)  # m between intersections of a city map
CITY_JITTER = 5.0  # m, intersection offsets of a city map (S-bends stay gentle)
CITY_YAW = 0.02  # rad, largest grid rotation of a city map
# rad, largest rotation of a block map's grid: its streets run at any angle to the map's
# axes, as real streets do (the converted real scenes' vehicle headings are spread over
# the whole quarter turn); on axis-aligned streets millimetre boxes round along one axis
# only, which gives near-zero accelerations and yaw rates an unreal, lumpy distribution
GRID_YAW_MAX = math.pi / 4
CITY_MARGIN = 280.0  # m kept free at the canvas edges for the stubs (curved: ~200 m)


def build_map(location: str, seed: int, grid: int = 5, city: bool = False) -> SynthMap:
    """The road network of ``location`` for ``seed`` (deterministic).

    ``city``: as many intersections as fit the canvas (spacing 120-150 m, a margin of
    CITY_MARGIN at each edge) instead of a ``grid`` x ``grid`` block in the middle.
    """
    width, height, left_hand = LOCATIONS[location]
    rng = np.random.default_rng([seed, 7, list(LOCATIONS).index(location)])
    token = _Tokens(np.random.default_rng([seed, 8, list(LOCATIONS).index(location)]))
    side = 1 if left_hand else -1
    jitter_m = 15.0
    if city:
        spacing = (float(rng.uniform(*CITY_SPACING)), float(rng.uniform(*CITY_SPACING)))
        grid_yaw = float(rng.uniform(-CITY_YAW, CITY_YAW))
        nx = max(2, int((width - 2 * CITY_MARGIN) // spacing[0]) + 1)
        ny = max(2, int((height - 2 * CITY_MARGIN) // spacing[1]) + 1)
        jitter_m = CITY_JITTER
    else:
        nx = ny = grid
        spacing = (float(rng.uniform(170, 210)), float(rng.uniform(170, 210)))
        grid_yaw = float(rng.uniform(-GRID_YAW_MAX, GRID_YAW_MAX))
    row_lanes = [int(rng.choice([2, 3], p=[0.7, 0.3])) for _ in range(ny)]
    col_lanes = [int(rng.choice([2, 3], p=[0.7, 0.3])) for _ in range(nx)]
    row_w = [float(rng.uniform(3.2, 3.7)) for _ in range(ny)]
    col_w = [float(rng.uniform(3.2, 3.7)) for _ in range(nx)]
    row_hw = [row_lanes[j] * row_w[j] + SHOULDER for j in range(ny)]
    col_hw = [col_lanes[i] * col_w[i] + SHOULDER for i in range(nx)]
    u_grid, n_grid = _rot(grid_yaw)
    origin = (
        np.array([width / 2, height / 2])
        - ((nx - 1) * spacing[0] / 2) * u_grid
        - ((ny - 1) * spacing[1] / 2) * n_grid
    )

    inters: list[Intersection] = []
    index: dict[tuple[int, int], int] = {}
    for j in range(ny):
        for i in range(nx):
            jitter = rng.uniform(-jitter_m, jitter_m, size=2) if rng.random() < 0.7 else np.zeros(2)
            center = (
                origin
                + (i * spacing[0] + jitter[0]) * u_grid
                + (j * spacing[1] + jitter[1]) * n_grid
            )
            street_hw = [row_hw[j], col_hw[i], row_hw[j], col_hw[i]]
            mouth = [col_hw[i] + MOUTH_MARGIN, row_hw[j] + MOUTH_MARGIN] * 2
            index[(i, j)] = len(inters)
            inters.append(
                Intersection(center=center, yaw=grid_yaw, street_hw=street_hw, mouth=mouth)
            )

    # Edges: (from (i, j), arm, to (i, j) or None); drop some inner ones (T-junctions).
    edges: list[tuple[tuple[int, int], int, tuple[int, int] | None]] = []
    for j in range(ny):
        for i in range(nx):
            if i + 1 < nx:
                edges.append(((i, j), 0, (i + 1, j)))
            if j + 1 < ny:
                edges.append(((i, j), 1, (i, j + 1)))
            if i == 0:
                edges.append(((i, j), 2, None))
            if i == nx - 1:
                edges.append(((i, j), 0, None))
            if j == 0:
                edges.append(((i, j), 3, None))
            if j == ny - 1:
                edges.append(((i, j), 1, None))
    arm_count = {key: 4 for key in index}
    inner = [k for k, e in enumerate(edges) if e[2] is not None]
    dropped: set[int] = set()
    for k in rng.permutation(inner)[: max(0, len(inner) // 10)]:
        a, _, b = edges[int(k)]
        assert b is not None
        if arm_count[a] > 3 and arm_count[b] > 3:
            arm_count[a] -= 1
            arm_count[b] -= 1
            dropped.add(int(k))
    stub_turn = int(rng.choice([-1, 1]))  # pinwheel: every curved stub bends the same way

    roads: list[Road] = []
    lanes: list[Lane] = []
    for k, (a_key, arm, b_key) in enumerate(edges):
        if k in dropped:
            continue
        ia = index[a_key]
        xa = inters[ia]
        yaw = xa.yaw + arm * math.pi / 2
        u, n = _rot(yaw)
        start_xy = xa.center + xa.mouth[arm] * u
        start: Pose = (float(start_xy[0]), float(start_xy[1]), yaw)
        if arm in (0, 2):
            j = a_key[1]
            n_lanes, lane_w, hw = row_lanes[j], row_w[j], row_hw[j]
        else:
            i = a_key[0]
            n_lanes, lane_w, hw = col_lanes[i], col_w[i], col_hw[i]
        if b_key is not None:
            ib = index[b_key]
            xb = inters[ib]
            to_arm = (arm + 2) % 4
            end_xy = xb.center + xb.mouth[to_arm] * _rot(xb.yaw + to_arm * math.pi / 2)[0]
            rel = end_xy - start_xy
            pieces = _s_bend(float(rel @ u), float(rel @ n), rng)
        else:
            ib, to_arm = -1, -1
            pieces = [Piece(0, 0.0, float(rng.uniform(25, 40)))]
            if rng.random() < 0.6:
                radius = float(rng.uniform(50, 80))
                pieces.append(
                    Piece(stub_turn, radius, radius * math.radians(float(rng.uniform(35, 70))))
                )
            pieces.append(Piece(0, 0.0, float(rng.uniform(30, 60))))
        length = path_length(pieces)
        st = dense_stations(length, DENSE_STEP)
        rx, ry, ryaw = sample_path(start, pieces, st)
        road = Road(
            start=start,
            pieces=pieces,
            length=length,
            n_lanes=n_lanes,
            lane_width=lane_w,
            half_width=hw,
            from_int=ia,
            from_arm=arm,
            to_int=ib,
            to_arm=to_arm,
            ref=np.stack([rx, ry, ryaw], axis=1),
        )
        rid = len(roads)
        roads.append(road)
        xa.arms[arm] = rid
        if ib >= 0:
            inters[ib].arms[to_arm] = rid
        normal = np.stack([-np.sin(ryaw), np.cos(ryaw)], axis=1)
        for direction in (1, -1):
            for kk in range(n_lanes):
                d = direction * side * (kk + 0.5) * lane_w
                xy = road.ref[:, :2] + d * normal
                lp = offset_pieces(pieces, d)
                if direction == 1:
                    lstart: Pose = (float(xy[0, 0]), float(xy[0, 1]), yaw)
                    end_int, end_arm = ib, to_arm
                else:
                    xy = xy[::-1].copy()
                    lp = reverse_pieces(lp)
                    lstart = (float(xy[0, 0]), float(xy[0, 1]), float(ryaw[-1]) + math.pi)
                    end_int, end_arm = ia, arm
                lane = Lane(
                    token=token(),
                    is_connector=False,
                    start=lstart,
                    pieces=lp,
                    xy=xy,
                    road=rid,
                    direction=direction,
                    index=kk,
                    offset=d,
                    intersection=end_int,
                    arm=end_arm,
                ).finish(ryaw if direction == 1 else ryaw[::-1] + math.pi)
                lid = len(lanes)
                lanes.append(lane)
                (road.fwd if direction == 1 else road.bwd).append(lid)
        if ib >= 0:
            inters[ib].incoming[to_arm] = road.fwd
            inters[ib].outgoing[to_arm] = road.bwd
        xa.incoming[arm] = road.bwd
        xa.outgoing[arm] = road.fwd

    # Lane connectors.
    near_name, far_name = ("left", "right") if left_hand else ("right", "left")
    for xi, x in enumerate(inters):
        for arm, incoming in sorted(x.incoming.items()):
            straight, left, right = (arm + 2) % 4, (arm + 3) % 4, (arm + 1) % 4
            near, far = (left, right) if left_hand else (right, left)
            n_in = len(incoming)
            for kk, lid in enumerate(incoming):
                targets: list[tuple[str, int]] = []
                if straight in x.outgoing:
                    out = x.outgoing[straight]
                    targets.append(("straight", out[min(kk, len(out) - 1)]))
                    if kk == n_in - 1 and near in x.outgoing:
                        targets.append((near_name, x.outgoing[near][-1]))
                    if kk == 0 and far in x.outgoing:
                        targets.append((far_name, x.outgoing[far][0]))
                else:  # stem of a T: every lane turns
                    if kk >= n_in / 2 and near in x.outgoing:
                        out = x.outgoing[near]
                        targets.append((near_name, out[max(0, len(out) - n_in + kk)]))
                    if kk < n_in / 2 and far in x.outgoing:
                        out = x.outgoing[far]
                        targets.append((far_name, out[min(kk, len(out) - 1)]))
                for turn, target in targets:
                    lanes.append(_connector(lanes[lid], lanes[target], turn, xi, token))
                    cid = len(lanes) - 1
                    lanes[lid].outgoing.append(cid)
                    lanes[target].incoming.append(cid)
                    lanes[cid].incoming.append(lid)
                    lanes[cid].outgoing.append(target)

    smap = SynthMap(
        location=location,
        left_hand=left_hand,
        roads=roads,
        lanes=lanes,
        intersections=inters,
        json_obj={},
    )
    smap.json_obj = _map_json(smap, token, width, height)
    return smap


def _connector(src: Lane, dst: Lane, turn: str, where: int, token: _Tokens) -> Lane:
    """Centreline from the end of ``src`` to the start of ``dst``: straight, or straight + 90 deg arc."""
    x0, y0, yaw0 = path_end(src.start, src.pieces)
    x1, y1, yaw1 = dst.start
    u, n = _rot(yaw0)
    rel = np.array([x1 - x0, y1 - y0])
    dx, dy = float(rel @ u), float(rel @ n)
    dyaw = float(wrap_angle(yaw1 - yaw0))
    if turn == "straight":
        if abs(dy) > 1e-6 or abs(dyaw) > 1e-9:
            raise ValueError(
                f"straight connector with lateral offset {dy} m, heading change {dyaw}"
            )
        pieces = [Piece(0, 0.0, dx)]
    else:
        sign = 1 if dy > 0 else -1
        if abs(abs(dyaw) - math.pi / 2) > 1e-6 or sign * dyaw < 0:
            raise ValueError(f"turn connector with heading change {math.degrees(dyaw):.2f} deg")
        lat = abs(dy)
        radius = min(dx, lat)
        if radius < 2.0:
            raise ValueError(f"turn connector radius {radius:.2f} m is too tight")
        arc = Piece(sign, radius, radius * math.pi / 2)
        pieces = [
            p
            for p in (
                [Piece(0, 0.0, dx - lat), arc] if dx >= lat else [arc, Piece(0, 0.0, lat - dx)]
            )
            if p.length > 1e-9
        ]
    start: Pose = (x0, y0, yaw0)
    length = path_length(pieces)
    cx, cy, cyaw = sample_path(start, pieces, dense_stations(length, DENSE_STEP))
    lane = Lane(
        token=token(),
        is_connector=True,
        start=start,
        pieces=pieces,
        xy=np.stack([cx, cy], axis=1),
        turn=turn,
        intersection=where,
    )
    return lane.finish(cyaw)
