"""One scene: :func:`simulate_scene` around one intersection of a road network.

The ego and the queued vehicles on the approach lanes, lane changers, cyclists, parked
cars (shoulders and a car park), pedestrians and static objects, in that priority
order; an agent whose box would overlap one kept before it is dropped, and each is
annotated over its longest run within its sensing radius of the ego (see the package
docstring of :mod:`trajbench.converters.synthetic`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trajbench.converters.synthetic.annotation import annotate
from trajbench.converters.synthetic.config import (
    REALISTIC_MOVING_SHARES,
    VEHICLE_TYPES,
    SynthConfig,
    _pick,
)
from trajbench.converters.synthetic.keyframes import keyframe_times_us
from trajbench.converters.synthetic.network import SynthMap
from trajbench.converters.synthetic.roadside import roadside_candidates
from trajbench.converters.synthetic.traffic import (
    ACCEL_RANGE_MPS2,
    ALL_RED_S,
    BRAKE_RANGE_MPS2,
    CYCLIST_CURB_OFFSET,
    GREEN_S,
    LATERAL_ACC_RANGE_MPS2,
    SIM_DT,
    SIM_LEAD,
    SLOW_PROBABILITY,
    SPEED_DRIFT_SIGMA,
    SPEED_DRIFT_TAU_S,
    TURN_WEIGHT,
    YIELD_PROBABILITY,
    Agent,
    Candidate,
    SceneResult,
    _allowed_speed,
    _box_conflicts,
    _build_route,
    _choose,
    _describe,
    _drive,
    _longest_run,
    _Route,
    _signal_green,
    speed_drift,
)

EGO_CRUISE_MPS = (8.0, 14.0)  # range of the ego's cruise speed
EGO_START_M = (15.0, 90.0)  # range of the ego's start, m before its approach's stop line
# where a platoon's first vehicle starts, m from the approach lane's stop line (+ = past it)
SPAWN_WINDOW_M = (-200.0, 160.0)
# range of the sensing radius (m from the ego within which an agent is annotated) of a
# vehicle and of a cyclist
VEHICLE_RADIUS_M = (60.0, 140.0)
CYCLIST_RADIUS_M = (45.0, 75.0)


def simulate_scene(smap: SynthMap, rng: np.random.Generator, config: SynthConfig) -> SceneResult:
    """One scene around a randomly chosen intersection of ``smap`` (see the package doc)."""
    n_kf = int(rng.integers(config.keyframes_min, config.keyframes_max + 1))
    times_us = keyframe_times_us(
        n_kf, config.jitter_ms, config.sweep_shift_share, config.sweep_shift_run, rng
    )
    times = times_us / 1e6
    xi = int(rng.integers(len(smap.intersections)))
    x = smap.intersections[xi]
    cycle = (
        float(rng.uniform(*GREEN_S)),
        float(rng.uniform(*GREEN_S)),
        ALL_RED_S,
        float(rng.uniform(0, 60)),
    )
    side = smap.traffic_side
    t_grid = np.arange(-SIM_LEAD, times[-1] + 2 * SIM_DT, SIM_DT)
    realistic = config.density == "realistic"

    # ---- vehicle routes -------------------------------------------------------------
    specs: list[dict[str, Any]] = []  # per simulated vehicle

    def route_from(
        approach: int,
        change: str,
        force_turn: str | None = None,
        upstream: list[tuple[int, int]] | None = None,
    ) -> tuple[_Route, tuple[float, float] | None]:
        lane = smap.lanes[approach]
        legs: list[tuple[int, int]] = []
        if upstream is not None:
            legs += upstream
        elif lane.incoming:
            conn = _choose(rng, lane.incoming)
            legs += [(smap.lanes[conn].incoming[0],) * 2, (conn, conn)]
        approach_leg = len(legs)
        change_at: tuple[float, float] | None = None
        road = smap.roads[lane.road]
        lanes_same_dir = road.fwd if lane.direction == 1 else road.bwd
        current = approach
        if change == "approach" and road.n_lanes > 1:
            k2 = lane.index + (
                1
                if lane.index == 0
                else -1
                if lane.index == road.n_lanes - 1
                else int(rng.choice([-1, 1]))
            )
            start = float(rng.uniform(0.2, 0.5)) * road.length
            change_at = (start, start + float(rng.uniform(30, 45)))
            current = lanes_same_dir[k2]
            legs.append((approach, current))
        else:
            legs.append((approach, approach))
        exits = smap.lanes[current].outgoing
        if force_turn is not None:
            exits = [c for c in exits if smap.lanes[c].turn == force_turn] or exits
        if exits:
            weights = np.array(
                [1.0 if smap.lanes[c].turn == "straight" else TURN_WEIGHT for c in exits]
            )
            conn = exits[int(rng.choice(len(exits), p=weights / weights.sum()))]
            legs.append((conn, conn))
            out_lane = smap.lanes[conn].outgoing[0]
            out_road = smap.roads[smap.lanes[out_lane].road]
            if change == "exit" and out_road.n_lanes > 1 and change_at is None:
                ol = smap.lanes[out_lane]
                same = out_road.fwd if ol.direction == 1 else out_road.bwd
                k2 = ol.index + (
                    1
                    if ol.index == 0
                    else -1
                    if ol.index == out_road.n_lanes - 1
                    else int(rng.choice([-1, 1]))
                )
                start = float(rng.uniform(15, 50))
                change_at = (start, start + float(rng.uniform(30, 45)))
                legs.append((out_lane, same[k2]))
                out_lane = same[k2]
            else:
                legs.append((out_lane, out_lane))
            nxt = smap.lanes[out_lane].outgoing
            if nxt:
                c2 = _choose(rng, nxt)
                legs += [(c2, c2), (smap.lanes[c2].outgoing[0],) * 2]
        return _build_route(smap, legs, approach_leg, change_at), change_at

    type_names = list(VEHICLE_TYPES)
    type_cdf = np.cumsum([VEHICLE_TYPES[n][0] for n in type_names])

    def vehicle_type() -> str:
        if realistic:
            return _pick(rng, REALISTIC_MOVING_SHARES)
        return type_names[
            min(int(np.searchsorted(type_cdf, rng.random() * type_cdf[-1])), len(type_names) - 1)
        ]

    def add_vehicle(route: _Route, category: str, s0: float, kind: str, platoon: int) -> None:
        _, wr, lr, hr, vr = VEHICLE_TYPES.get(
            category, (0, (0.55, 0.7), (1.6, 1.9), (1.2, 1.4), (3.0, 6.0))
        )
        size = (float(rng.uniform(*wr)), float(rng.uniform(*lr)), float(rng.uniform(*hr)))
        cruise = float(rng.uniform(*vr))
        specs.append(
            {
                "route": route,
                "category": category,
                "s0": s0,
                "size": size,
                "cruise": cruise,
                "kind": kind,
                "platoon": platoon,
                "a_max": float(rng.uniform(*ACCEL_RANGE_MPS2)),
                "b": float(rng.uniform(*BRAKE_RANGE_MPS2)),
                "headway": float(rng.uniform(1.0, 1.8)),
                "lat_acc": float(rng.uniform(*LATERAL_ACC_RANGE_MPS2)),
                "radius": float(
                    rng.uniform(*(CYCLIST_RADIUS_M if kind == "cyclist" else VEHICLE_RADIUS_M))
                ),
            }
        )

    approaches = [(arm, lid) for arm, lids in sorted(x.incoming.items()) for lid in lids]
    # Ego: approaches the intersection, drives through it.
    _, ego_lane = approaches[int(rng.integers(len(approaches)))]
    ego_route, _ = route_from(ego_lane, "none")
    ego_s0 = ego_route.s_stop - float(rng.uniform(*EGO_START_M))
    add_vehicle(ego_route, "vehicle.car", ego_s0, "ego", 0)
    specs[0]["cruise"] = float(rng.uniform(*EGO_CRUISE_MPS))
    platoon_members: dict[int, list[int]] = {}
    for pi, (_, lid) in enumerate(approaches):
        count = int(rng.poisson(config.vehicles_per_lane))
        ego_here = lid == ego_lane
        if count == 0 and not ego_here:
            continue
        shared = ego_route if ego_here else route_from(lid, "none")[0]
        members: list[int] = [0] if ego_here else []
        pos = float(rng.uniform(*SPAWN_WINDOW_M)) + shared.s_stop
        upstream = shared.legs[: shared.legs.index((lid, lid))]
        for _ in range(count):
            if ego_here and abs(pos - ego_s0) < 14.0:
                pos = ego_s0 - 14.0 - float(rng.uniform(0, 15))
            if pos < shared.s[0] + 5:
                break
            r, _ = route_from(lid, "none", upstream=upstream)
            add_vehicle(r, vehicle_type(), pos, "vehicle", pi)
            members.append(len(specs) - 1)
            pos -= specs[-1]["size"][1] + float(rng.uniform(4, 30))
        platoon_members[pi] = members
    # Lane changers (alone: no leader, nobody follows them), cyclists near the curb.
    for _ in range(int(rng.poisson(config.lane_change_probability * len(approaches)))):
        _, lid = approaches[int(rng.integers(len(approaches)))]
        where = "approach" if rng.random() < 0.5 else "exit"
        r, change_at = route_from(lid, where)
        if change_at is None:
            continue
        if where == "approach":
            s0 = float(rng.uniform(change_at[0] - 60, change_at[0] - 5))
        else:
            s0 = float(rng.uniform(r.s_stop - 120, r.s_stop - 10))
        add_vehicle(r, vehicle_type(), max(s0, float(r.s[0]) + 5), "vehicle", -1)
    for _ in range(int(rng.integers(config.cyclists[0], config.cyclists[1] + 1))):
        curb = [
            (arm, lid)
            for arm, lid in approaches
            if smap.lanes[lid].index == smap.roads[smap.lanes[lid].road].n_lanes - 1
        ]
        arm, lid = curb[int(rng.integers(len(curb)))]
        r, _ = route_from(lid, "none", force_turn="straight")
        add_vehicle(
            r, "vehicle.bicycle", float(rng.uniform(r.s_stop - 120, r.s_stop + 10)), "cyclist", -1
        )

    n_veh = len(specs)
    # Leader: the member ahead in the same platoon, while both are on their shared lanes.
    leader = np.full(n_veh, -1)
    shared_hi = np.full(n_veh, -np.inf)
    for members in platoon_members.values():
        ordered = sorted(members, key=lambda i: -specs[i]["s0"])
        for ahead, behind in zip(ordered[:-1], ordered[1:], strict=True):
            ra, rb = specs[ahead]["route"], specs[behind]["route"]
            common = 0
            for la, lb in zip(ra.legs, rb.legs, strict=False):
                if la != lb:
                    break
                common += 1
            if common == 0:
                continue
            leader[behind] = ahead
            shared_hi[behind] = float(rb.leg_end_s[common - 1])

    routes = [sp["route"] for sp in specs]
    offsets = np.arange(n_veh) * 1e5
    s_all = np.concatenate([r.s + off for r, off in zip(routes, offsets, strict=True)])
    x_all = np.concatenate([r.xy[:, 0] for r in routes])
    y_all = np.concatenate([r.xy[:, 1] for r in routes])
    yaw_all = np.concatenate([r.yaw for r in routes])
    v_all = np.concatenate(
        [
            _allowed_speed(r, sp["cruise"], sp["lat_acc"], 2.5)
            for r, sp in zip(routes, specs, strict=True)
        ]
    )
    s_lo = np.array([r.s[0] for r in routes])
    s_hi = np.array([r.s[-1] for r in routes])
    s_stop = np.array([r.s_stop for r in routes])
    group = np.array([r.group for r in routes])
    half_len = np.array([sp["size"][1] / 2 for sp in specs])
    a_max = np.array([sp["a_max"] for sp in specs])
    b_comf = np.array([sp["b"] for sp in specs])
    headway = np.array([sp["headway"] for sp in specs])
    s = np.array([sp["s0"] for sp in specs])
    s = np.clip(s, s_lo, s_hi)
    v = np.interp(s + offsets, s_all, v_all)
    g0, g1 = _signal_green(-SIM_LEAD, cycle)
    red0 = np.where(group == 0, ~g0, ~g1)
    gap0 = s_stop - s - half_len - 1.0
    v = np.where(
        red0 & (gap0 > 0), np.minimum(v, np.sqrt(2 * 2.0 * np.maximum(gap0 - 3.0, 0.0))), v
    )
    # Yield events: brake to a stop for a while (a pedestrian, a car pulling out);
    # slow-downs: cruise at a fraction of the allowed speed for a while.
    yield_t = np.where(rng.random(n_veh) < YIELD_PROBABILITY, rng.uniform(-3, 16, n_veh), np.inf)
    yield_dur = rng.uniform(2, 6, n_veh)
    slow_t = np.where(rng.random(n_veh) < SLOW_PROBABILITY, rng.uniform(-3, 16, n_veh), np.inf)
    slow_dur = rng.uniform(2, 5, n_veh)
    slow_factor = rng.uniform(0.35, 0.7, n_veh)
    s_hist, v_hist = _drive(
        t_grid,
        s,
        v,
        offsets,
        s_all,
        v_all,
        s_hi,
        s_stop - half_len - 1.0,
        half_len,
        leader,
        shared_hi,
        a_max,
        b_comf,
        headway,
        group,
        cycle,
        (yield_t, yield_dur),
        (slow_t, slow_dur, slow_factor),
        speed_drift(len(t_grid), n_veh, SPEED_DRIFT_SIGMA, SPEED_DRIFT_TAU_S, rng),
    )

    # keyframes
    grid_pos = (times + SIM_LEAD) / SIM_DT
    i0 = np.minimum(np.floor(grid_pos).astype(int), len(t_grid) - 2)
    frac = (grid_pos - i0)[:, None]
    s_kf = s_hist[i0] * (1 - frac) + s_hist[i0 + 1] * frac
    v_kf = v_hist[i0] * (1 - frac) + v_hist[i0 + 1] * frac
    q = s_kf + offsets[None, :]
    vx = np.interp(q, s_all, x_all)
    vy = np.interp(q, s_all, y_all)
    vyaw = np.interp(q, s_all, yaw_all)
    for vi, sp in enumerate(specs):
        if sp["kind"] == "cyclist":
            shift = (
                CYCLIST_CURB_OFFSET * -side
            )  # toward the curb: right of travel when driving right
            vx[:, vi] += shift * np.sin(vyaw[:, vi])
            vy[:, vi] -= shift * np.cos(vyaw[:, vi])
    ego_xy = np.stack([vx[:, 0], vy[:, 0]], axis=1)

    # Every candidate agent, in priority order (see Candidate).
    candidates: list[Candidate] = []
    for vi, sp in enumerate(specs):
        inside = (s_kf[:, vi] > s_lo[vi] + 0.5) & (s_kf[:, vi] < s_hi[vi] - 0.5)
        candidates.append(
            (
                sp["category"],
                sp["size"],
                np.stack([vx[:, vi], vy[:, vi]], axis=1),
                vyaw[:, vi],
                v_kf[:, vi],
                inside,
                sp["radius"],
                sp["kind"],
            )
        )

    candidates += roadside_candidates(smap, xi, rng, config, times)

    # ---- drop agents whose boxes would overlap an agent kept before them ---------------
    cxy = np.stack([c[2] for c in candidates], axis=1)
    cyaw = np.stack([c[3] for c in candidates], axis=1)
    cvalid = np.stack([c[5] for c in candidates], axis=1)
    width = np.array([c[1][0] for c in candidates])
    length = np.array([c[1][1] for c in candidates])
    conflict = _box_conflicts(cxy, cyaw, length, width, cvalid, margin=0.3)
    is_ped = np.array([c[7] == "pedestrian" for c in candidates])
    conflict &= ~(is_ped[:, None] & is_ped[None, :])
    kept: list[int] = []
    for i in range(len(candidates)):
        if not conflict[i, kept].any():
            kept.append(i)

    agents: list[Agent] = []
    for i in kept:
        category, size, xy, yaw, speed, valid, radius, kind = candidates[i]
        if kind == "ego":
            continue
        dist = np.linalg.norm(xy - ego_xy, axis=1)
        start, run = _longest_run((dist < radius) & valid)
        if run and rng.random() < 0.15:  # occlusion: seen later or lost earlier
            cut = int(rng.integers(1, max(2, run // 2)))
            start, run = (start + cut, run - cut) if rng.random() < 0.5 else (start, run - cut)
        if run <= 0:
            continue
        sl = slice(start, start + run)
        seen_xy, seen_yaw = annotate(xy[sl], yaw[sl], times[sl], kind, rng, speed[sl])
        agents.append(
            Agent(
                category=category,
                size=size,
                first=start,
                xy=seen_xy,
                yaw=seen_yaw,
                speed=speed[sl],
                distance=dist[sl],
                kind=kind,
            )
        )

    turns = {smap.lanes[leg[0]].turn for leg in ego_route.legs if smap.lanes[leg[0]].is_connector}
    description = _describe(smap.location, turns, agents)
    return SceneResult(
        location=smap.location, times=times_us, agents=agents, description=description
    )
