"""Traffic on the road network: agents, lane routes, the driver model and walks.

The records a simulated scene gives (:class:`Agent`, :class:`SceneResult`); vehicle
routes along chains of lanes with smooth lane changes (:func:`_build_route`), their
speed limits (:func:`_allowed_speed`) and the intelligent-driver-model integration of
all vehicles with signals, queues and yield events (:func:`_drive`); the box-overlap
test (:func:`_box_conflicts`); poses beside a street (:func:`_road_pose`) and pedestrian
walks (:func:`_pedestrian_path`). :mod:`~trajbench.converters.synthetic.scene` puts them together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from trajbench.converters.synthetic.network import (
    CHAMFER,
    CROSSING_DEPTH,
    DENSE_STEP,
    SIDEWALK,
    SynthMap,
)

SIM_DT = 0.25
CYCLIST_CURB_OFFSET = 0.6  # m from the curbside lane's centre toward the curb
SIM_LEAD = 4.0  # s simulated before the first keyframe


@dataclass
class Agent:
    """An annotated object over a contiguous run of keyframes."""

    category: str
    size: tuple[float, float, float]  # width, length, height
    first: int  # keyframe index of the first annotation
    xy: np.ndarray  # (n, 2)
    yaw: np.ndarray  # (n,)
    speed: np.ndarray  # (n,)
    distance: np.ndarray  # (n,) to the ego
    kind: str  # vehicle / parked / pedestrian / cyclist / static


@dataclass
class SceneResult:
    location: str
    times: np.ndarray  # keyframe timestamps, microseconds relative to the scene start
    agents: list[Agent]
    description: str


SPEED_DRIFT_SIGMA = 0.12  # spread of a driver's desired speed around the allowed one (log)
SPEED_DRIFT_TAU_S = 4.0  # s, how long a driver keeps a faster or slower pace
TURN_WEIGHT = 0.65  # weight of a turning connector against 1 for straight on
GREEN_S = (25.0, 50.0)  # range of a signal group's green time, s (cycles of 56-106 s)
ALL_RED_S = 3.0  # all-red time between the groups' greens, s
YIELD_PROBABILITY = 0.0  # share of vehicles that brake to a stop once (see _drive)
SLOW_PROBABILITY = 0.0  # share of vehicles that slow down once for a while
# ranges of a driver's IDM maximum acceleration, comfortable braking (m/s^2) and the
# lateral acceleration it takes curves with (v <= sqrt(a_lat / curvature))
ACCEL_RANGE_MPS2 = (0.8, 1.6)
BRAKE_RANGE_MPS2 = (1.2, 2.0)
LATERAL_ACC_RANGE_MPS2 = (1.2, 2.0)

# A candidate agent: (category, size, xy (K, 2), yaw (K,), speed (K,), valid (K,), radius, kind).
Candidate = tuple[
    str, tuple[float, float, float], np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, str
]


def _standing(
    category: str,
    size: tuple[float, float, float],
    xy: tuple[float, float],
    heading: float,
    valid: np.ndarray,
    radius: float,
    kind: str,
) -> Candidate:
    """A candidate that stands at ``xy`` with ``heading`` at every keyframe (speed 0)."""
    n_kf = len(valid)
    return (
        category,
        size,
        np.tile(list(xy), (n_kf, 1)),
        np.full(n_kf, heading),
        np.zeros(n_kf),
        valid,
        radius,
        kind,
    )


@dataclass
class _Route:
    legs: list[tuple[int, int]]  # (lane id, lane id after a lane change or same)
    xy: np.ndarray
    yaw: np.ndarray
    s: np.ndarray  # arc length, 0 at the start of the approach lane
    kappa: np.ndarray  # |curvature| of the lanes
    s_stop: float  # end of the approach lane (stop line of the watched intersection)
    group: int  # signal group of the approach arm (arm % 2)
    leg_end_s: np.ndarray  # arc length at the end of each leg


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _build_route(
    smap: SynthMap,
    legs: list[tuple[int, int]],
    approach_leg: int,
    change_at: tuple[float, float] | None,
) -> _Route:
    """Polyline of a chain of lanes/connectors; ``legs[i] = (a, b)`` changes lane a -> b.

    A lane change blends the two parallel lanes point by point (same reference stations):
    p = (1 - w) p_a + w p_b with w = smoothstep over the change interval.
    """
    xys: list[np.ndarray] = []
    yaws: list[np.ndarray] = []
    segs: list[np.ndarray] = []
    kappas: list[np.ndarray] = []
    leg_last: list[int] = []
    approach_start = count = 0
    for i, (a, b) in enumerate(legs):
        lane = smap.lanes[a]
        if b == a:
            xy, yaw, seg, kappa = lane.xy, lane.yaw, lane.seg, lane.kappa
        else:
            assert change_at is not None
            station = np.arange(len(lane.xy)) * DENSE_STEP
            wgt = _smoothstep((station - change_at[0]) / (change_at[1] - change_at[0]))[:, None]
            xy = (1.0 - wgt) * lane.xy + wgt * smap.lanes[b].xy
            d = np.diff(xy, axis=0)
            seg = np.linalg.norm(d, axis=1)
            seg_yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
            yaw = np.concatenate([seg_yaw[:1], 0.5 * (seg_yaw[:-1] + seg_yaw[1:]), seg_yaw[-1:]])
            yaw += 2 * math.pi * round((lane.yaw[0] - yaw[0]) / (2 * math.pi))
            kappa = np.maximum(lane.kappa, smap.lanes[b].kappa)
        if i > 0:
            yaw = yaw + 2 * math.pi * round((yaws[-1][-1] - yaw[0]) / (2 * math.pi))
            xy, yaw, kappa = xy[1:], yaw[1:], kappa[1:]
        if i == approach_leg:
            approach_start = count
        xys.append(xy)
        yaws.append(yaw)
        segs.append(seg)
        kappas.append(kappa)
        count += len(xy)
        leg_last.append(count - 1)
    pts = np.concatenate(xys)
    s = np.concatenate([[0.0], np.cumsum(np.concatenate(segs))])
    s -= s[approach_start]
    leg_end_s = s[np.array(leg_last)]
    approach_lane = smap.lanes[legs[approach_leg][1]]
    return _Route(
        legs=legs,
        xy=pts,
        yaw=np.concatenate(yaws),
        s=s,
        kappa=np.concatenate(kappas),
        s_stop=float(leg_end_s[approach_leg]),
        group=approach_lane.arm % 2,
        leg_end_s=leg_end_s,
    )


def _allowed_speed(route: _Route, cruise: float, lateral_acc: float, brake: float) -> np.ndarray:
    """Speed limit along the route with anticipation.

    v_lim = min(cruise, sqrt(a_lat / kappa)) with kappa the lanes' curvature;
    v_allowed(s)^2 = min_{s' >= s} (v_lim(s')^2 + 2 b (s' - s)).
    """
    v_lim = np.minimum(cruise, np.sqrt(lateral_acc / np.maximum(route.kappa, 1e-9)))
    key = v_lim**2 + 2 * brake * route.s
    key = np.minimum.accumulate(key[::-1])[::-1]
    return np.sqrt(np.maximum(key - 2 * brake * route.s, 0.0))


def _choose(rng: np.random.Generator, items: list[int]) -> int:
    return items[int(rng.integers(len(items)))]


def _signal_green(
    t: np.ndarray | float, cycle: tuple[float, float, float, float]
) -> tuple[Any, Any]:
    """Whether signal groups 0 (arms 0/2) and 1 (arms 1/3) are green at time t.

    cycle = (green_0, green_1, all_red, offset): group 0 green, all red, group 1 green, all red.
    """
    g0, g1, red, offset = cycle
    period = g0 + g1 + 2 * red
    tau = np.mod(np.asarray(t) + offset, period)
    return tau < g0, (tau >= g0 + red) & (tau < g0 + red + g1)


def _longest_run(mask: np.ndarray) -> tuple[int, int]:
    """(start, length) of the longest run of True (length 0 if none)."""
    best, best_start, start = 0, 0, -1
    for i, v in enumerate(mask.tolist() + [False]):
        if v and start < 0:
            start = i
        elif not v and start >= 0:
            if i - start > best:
                best, best_start = i - start, start
            start = -1
    return best_start, best


def _drive(
    t_grid: np.ndarray,
    s: np.ndarray,
    v: np.ndarray,
    offsets: np.ndarray,
    s_all: np.ndarray,
    v_all: np.ndarray,
    s_hi: np.ndarray,
    stop_at: np.ndarray,
    half_len: np.ndarray,
    leader: np.ndarray,
    shared_hi: np.ndarray,
    a_max: np.ndarray,
    b_comf: np.ndarray,
    headway: np.ndarray,
    group: np.ndarray,
    cycle: tuple[float, float, float, float],
    yields: tuple[np.ndarray, np.ndarray],
    slows: tuple[np.ndarray, np.ndarray, np.ndarray],
    drift: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Intelligent-driver-model integration of all vehicles of a scene along their routes.

    a = a_max [1 - (v / v_des)^4 - (s*(v, dv) / gap)^2], s* = 2 + v T + v dv / (2 sqrt(a_max b)),
    with v_des the route's allowed speed times ``drift`` (n_steps, n_veh: each driver's
    slowly wandering share of it, see :func:`speed_drift`) and a slow-down factor while
    one is on, and
    the gap to the leader (while both are on shared lanes) or to a stop point: the stop
    line while the approach's signal is red and the vehicle can still stop
    (gap > v^2 / 8, i.e. at 4 m/s^2), or a yield point v^2 / 4 + 3 m ahead while a yield
    event lasts. a is clipped to [-7, a_max]; s and v are integrated with step SIM_DT.
    Returns s and v at every time of ``t_grid`` (rows).
    """
    n_steps, n_veh = len(t_grid), len(s)
    tt = t_grid[:, None]
    slow = np.where((tt >= slows[0]) & (tt < slows[0] + slows[1]), slows[2], 1.0) * drift
    green0, green1 = _signal_green(t_grid, cycle)
    red = np.where(group == 0, ~green0[:, None], ~green1[:, None])
    yield_on = (tt >= yields[0]) & (tt < yields[0] + yields[1])
    first_on = np.argmax(yield_on, axis=0)
    starts: dict[int, list[int]] = {}
    for vi in np.flatnonzero(yield_on.any(axis=0)):
        starts.setdefault(int(first_on[vi]), []).append(int(vi))
    yield_pos = np.full(n_veh, np.inf)
    has_leader = leader >= 0
    lead = np.where(has_leader, leader, 0)
    lead_gap = half_len[lead] + half_len
    lead_limit = np.where(has_leader, shared_hi + half_len[lead] + 2.0, -np.inf)
    root = 2.0 * np.sqrt(a_max * b_comf)
    s_hist = np.empty((n_steps, n_veh))
    v_hist = np.empty((n_steps, n_veh))
    for step in range(n_steps):
        s_hist[step] = s
        v_hist[step] = v
        if step in starts:
            idx = starts[step]
            yield_pos[idx] = s[idx] + v[idx] ** 2 / 4.0 + half_len[idx] + 3.0
        vdes = np.interp(s + offsets, s_all, v_all) * slow[step]
        np.maximum(vdes, 0.5, out=vdes)
        acc = 1.0 - (v / vdes) ** 4
        s_lead = s[lead]
        s_star = 2.0 + np.maximum(0.0, v * headway + v * (v - v[lead]) / root)
        inter = np.where(
            s_lead <= lead_limit, (s_star / np.maximum(s_lead - s - lead_gap, 0.2)) ** 2, 0.0
        )
        gap = stop_at - s
        gap = np.where(red[step] & (gap > v * v / 8.0), gap, np.inf)
        gap = np.where(yield_on[step], np.minimum(gap, yield_pos - s - half_len), gap)
        s_star0 = 2.0 + v * headway + v * v / root
        np.maximum(inter, (s_star0 / np.maximum(gap + 2.0, 0.2)) ** 2, out=inter)
        acc = np.clip(a_max * (acc - inter), -7.0, a_max)
        v_new = np.maximum(v + acc * SIM_DT, 0.0)
        s = np.minimum(s + 0.5 * (v + v_new) * SIM_DT, s_hi)
        v = v_new
    return s_hist, v_hist


def speed_drift(
    n_steps: int, n_veh: int, sigma: float, tau_s: float, rng: np.random.Generator
) -> np.ndarray:
    """(n_steps, n_veh) factors exp(x) of the desired speed, x an Ornstein-Uhlenbeck process.

    x_0 ~ N(0, sigma^2), x_{t+1} = r x_t + sqrt(1 - r^2) sigma e_t with r = exp(-SIM_DT / tau_s)
    and e_t ~ N(0, 1): stationary N(0, sigma^2), correlation time tau_s. Drivers do not hold
    one speed: they drift around their cruise speed over several seconds.
    """
    r = math.exp(-SIM_DT / tau_s)
    noise = rng.normal(0.0, 1.0, (n_steps, n_veh))
    x = np.empty((n_steps, n_veh))
    x[0] = sigma * noise[0]
    scale = math.sqrt(1.0 - r * r) * sigma
    for step in range(1, n_steps):
        x[step] = r * x[step - 1] + scale * noise[step]
    return np.exp(x)


def _box_conflicts(
    xy: np.ndarray,
    yaw: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
    valid: np.ndarray,
    margin: float,
) -> np.ndarray:
    """(N, N) bool: boxes i and j (grown by ``margin``) overlap at some step where both are valid.

    Separating-axis test for oriented rectangles: with d the centre offset, D = yaw_j - yaw_i,
    half sizes (l, w), the boxes are apart iff on one of the four axes (u_i, n_i, u_j, n_j)
    |d . axis| > r_i + r_j, e.g. on u_i: r_i = l_i, r_j = l_j |cos D| + w_j |sin D|.
    """
    hl = (length + margin) / 2
    hw = (width + margin) / 2
    d = xy[:, None, :, :] - xy[:, :, None, :]  # [k, i, j] = xy_j - xy_i
    ci, si = np.cos(yaw)[:, :, None], np.sin(yaw)[:, :, None]
    cj, sj = np.cos(yaw)[:, None, :], np.sin(yaw)[:, None, :]
    cd = np.abs(ci * cj + si * sj)
    sd = np.abs(si * cj - ci * sj)
    dx, dy = d[..., 0], d[..., 1]
    hli, hwi = hl[None, :, None], hw[None, :, None]
    hlj, hwj = hl[None, None, :], hw[None, None, :]
    apart = np.abs(dx * ci + dy * si) > hli + hlj * cd + hwj * sd
    apart |= np.abs(-dx * si + dy * ci) > hwi + hlj * sd + hwj * cd
    apart |= np.abs(dx * cj + dy * sj) > hlj + hli * cd + hwi * sd
    apart |= np.abs(-dx * sj + dy * cj) > hwj + hli * sd + hwi * cd
    both = valid[:, :, None] & valid[:, None, :]
    out = (both & ~apart).any(axis=0)
    np.fill_diagonal(out, False)
    return out


def _road_pose(
    smap: SynthMap, xi: int, arm: int, dist: float, eta: float
) -> tuple[float, float, float]:
    """Point ``dist`` m beyond the mouth of ``arm`` along its street, ``eta`` m to the left of
    the outward direction, and the outward heading there."""
    x = smap.intersections[xi]
    road = smap.roads[x.arms[arm]]
    outward = road.from_int == xi and road.from_arm == arm
    station = dist if outward else road.length - dist
    idx = min(max(int(round(station / DENSE_STEP)), 0), len(road.ref) - 1)
    rx, ry, ryaw = road.ref[idx]
    heading = ryaw if outward else ryaw + math.pi
    return rx - eta * math.sin(heading), ry + eta * math.cos(heading), float(heading)


def _pedestrian_path(smap: SynthMap, xi: int, rng: np.random.Generator) -> np.ndarray:
    """Waypoints (global) of a walk on the sidewalks and crossings around intersection ``xi``.

    Either along one street's sidewalk, or along a sidewalk to the crossing of that arm,
    over it, round the corner and along the next street's sidewalk (the straight side of a
    T instead, where there is no next street). Sidewalk centres are 1.5 m outside the curb.
    """
    x = smap.intersections[xi]
    arm = _choose(rng, sorted(x.arms))
    hw = x.street_hw[arm]
    m = x.mouth[arm]
    walk = hw + SIDEWALK / 2
    sgn = int(rng.choice([-1, 1]))

    def along(arm_: int, d0: float, d1: float, eta: float) -> list[tuple[float, float]]:
        n = max(2, int(abs(d1 - d0) / 2.0) + 1)
        return [_road_pose(smap, xi, arm_, float(d), eta)[:2] for d in np.linspace(d0, d1, n)]

    if rng.random() < 0.55:
        xc = m - CROSSING_DEPTH / 2
        pts = along(arm, float(rng.uniform(6, 30)), 0.0, sgn * walk)
        pts += [x.to_global(arm, xc, sgn * walk), x.to_global(arm, xc, -sgn * walk)]
        turn_arm = (arm - sgn) % 4
        if turn_arm in x.arms:
            hw_t = x.street_hw[turn_arm]
            pts.append(x.to_global(arm, hw_t + SIDEWALK / 2, -sgn * (hw + CHAMFER + 1.0)))
            pts += along(turn_arm, 0.0, float(rng.uniform(5, 30)), sgn * (hw_t + SIDEWALK / 2))
        else:
            pts.append(x.to_global(arm, -float(rng.uniform(3, 12)), -sgn * walk))
    else:
        d0 = float(rng.uniform(2, 60))
        d1 = d0 + float(rng.choice([-1, 1])) * float(rng.uniform(5, 40))
        pts = along(arm, d0, float(np.clip(d1, 2, 100)), sgn * walk)
    if rng.random() < 0.5:
        pts = pts[::-1]
    return np.array(pts)


def _describe(location: str, ego_turns: set[str], agents: list[Agent]) -> str:
    """The scene description: location, what the ego does, which kinds of agents it sees."""
    turns = ego_turns
    kinds = {a.kind for a in agents}
    description = ", ".join(
        part
        for part in (
            f"synthetic {location}",
            "signalised intersection",
            f"ego {'goes straight' if turns <= {'straight'} else 'turns ' + '/'.join(sorted(turns - {'straight'}))}",
            f"{sum(a.kind == 'vehicle' for a in agents)} moving vehicles",
            "parked cars" if "parked" in kinds else "",
            "peds" if "pedestrian" in kinds else "",
            "cyclist" if "cyclist" in kinds else "",
        )
        if part
    )
    return description
