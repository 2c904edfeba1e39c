"""Table records of one scene: scene, samples, instances, annotations, prediction entries,
and the front camera's sensor records.

:func:`_scene_records` turns a simulated :class:`~trajbench.converters.synthetic.traffic.SceneResult`
into v1.0 table records (tokens, chains, translations, rotations, lidar / radar points,
visibility, attributes); :func:`prediction_entries_of` is the prediction-split rule;
:func:`_static_tables` the category, attribute, visibility and sensor tables;
:func:`_sensor_records` one ``CAM_FRONT`` ``calibrated_sensor`` record per scene and, per
keyframe, one key-frame ``sample_data`` record and its ``ego_pose`` (same token, as in
nuScenes), placed where :func:`ego_track` finds the simulated ego. No image files are
written. Sensor-record tokens are MD5 digests of the scene token and the keyframe index,
so writing them draws nothing from any random stream.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from trajbench.converters.synthetic.names import (
    ATTRIBUTES,
    CATEGORIES,
    FUTURE_STEPS,
    PAST_STEPS,
    SENSORS,
    VISIBILITIES,
)
from trajbench.converters.synthetic.network import _Tokens
from trajbench.converters.synthetic.traffic import Agent, SceneResult


def _quaternion(yaw: np.ndarray) -> np.ndarray:
    """Rotation about z as [w, x, y, z] = [cos(yaw/2), 0, 0, sin(yaw/2)]."""
    out = np.zeros((len(yaw), 4))
    out[:, 0] = np.cos(yaw / 2)
    out[:, 3] = np.sin(yaw / 2)
    return out


def _attribute_name(agent: Agent, i: int) -> str | None:
    if agent.kind == "static":  # movable / static objects carry no attribute in nuScenes
        return None
    moving = agent.speed[i] > 0.3
    if agent.kind == "parked":
        return "vehicle.parked"
    if agent.kind == "pedestrian":
        return "pedestrian.moving" if moving else "pedestrian.standing"
    if agent.kind == "cyclist" or agent.category == "vehicle.motorcycle":
        return "cycle.with_rider"
    return "vehicle.moving" if moving else "vehicle.stopped"


def prediction_entries_of(
    translations: np.ndarray, is_vehicle: bool, threshold_m: float
) -> np.ndarray:
    """Indices of one instance's annotations that enter the prediction split.

    An annotation i (of n, in chain order) qualifies iff the instance is a vehicle,
    i + 12 < n (12 next annotations) and max_j ||p_j - p_i|| >= threshold over
    j in [max(0, i - 4), i + 12] (not stationary).
    """
    n = len(translations)
    if not is_vehicle or n <= FUTURE_STEPS:
        return np.zeros(0, dtype=int)
    keep = []
    xy = translations[:, :2]
    for i in range(n - FUTURE_STEPS):
        window = xy[max(0, i - PAST_STEPS) : i + FUTURE_STEPS + 1]
        if np.max(np.linalg.norm(window - xy[i], axis=1)) >= threshold_m:
            keep.append(i)
    return np.array(keep, dtype=int)


def _scene_records(
    name: str,
    result: SceneResult,
    start_us: int,
    log_token: str,
    token: _Tokens,
    lookups: dict[str, dict[str, str]],
    rng: np.random.Generator,
    threshold_m: float,
) -> tuple[
    dict[str, Any], list[dict[str, Any]], list[dict[str, Any]], list[dict[str, Any]], list[str]
]:
    """scene record, sample / instance / sample_annotation records, prediction entries."""
    scene_token = token()
    sample_tokens = [token() for _ in result.times]
    samples = [
        {
            "token": t,
            "timestamp": int(start_us + result.times[k]),
            "prev": sample_tokens[k - 1] if k else "",
            "next": sample_tokens[k + 1] if k + 1 < len(sample_tokens) else "",
            "scene_token": scene_token,
        }
        for k, t in enumerate(sample_tokens)
    ]
    instances: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    entries: list[tuple[int, int, str]] = []
    for agent in result.agents:
        inst = token()
        n = len(agent.xy)
        ann_tokens = [token() for _ in range(n)]
        width, length, height = agent.size
        z = height / 2 + 0.05
        trans = np.round(np.column_stack([agent.xy, np.full(n, z)]), 3)
        rot = np.round(_quaternion(agent.yaw), 6)
        lidar = np.maximum(
            0,
            np.round(
                6000.0 * np.exp(-agent.distance / 10.0) * (width * height / 3.0)
                + rng.normal(0, 3, n)
            ),
        ).astype(int)
        radar = np.where(
            agent.category.startswith("vehicle."),
            rng.poisson(np.maximum(0.2, 6.0 * np.exp(-agent.distance / 25.0))),
            0,
        )
        visibility = np.clip(4 - (agent.distance // 18).astype(int) - (rng.random(n) < 0.15), 1, 4)
        size = [round(width, 3), round(length, 3), round(height, 3)]
        attribute = lookups["attribute"]
        names_ = [_attribute_name(agent, i) for i in range(n)]
        attrs = [[attribute[a]] if a is not None else [] for a in names_]
        prev = [""] + ann_tokens[:-1]
        nxt = ann_tokens[1:] + [""]
        annotations.extend(
            {
                "token": ann_tokens[i],
                "sample_token": sample_tokens[agent.first + i],
                "instance_token": inst,
                "visibility_token": vis,
                "attribute_tokens": attrs[i],
                "translation": t_,
                "size": size,
                "rotation": r_,
                "prev": prev[i],
                "next": nxt[i],
                "num_lidar_pts": li,
                "num_radar_pts": ra,
            }
            for i, (vis, t_, r_, li, ra) in enumerate(
                zip(
                    visibility.astype(str).tolist(),
                    trans.tolist(),
                    rot.tolist(),
                    lidar.tolist(),
                    radar.astype(int).tolist(),
                    strict=True,
                )
            )
        )
        instances.append(
            {
                "token": inst,
                "category_token": lookups["category"][agent.category],
                "nbr_annotations": n,
                "first_annotation_token": ann_tokens[0],
                "last_annotation_token": ann_tokens[-1],
            }
        )
        for i in prediction_entries_of(trans, agent.category.startswith("vehicle."), threshold_m):
            entries.append(
                (
                    agent.first + int(i),
                    len(instances) - 1,
                    f"{inst}_{sample_tokens[agent.first + int(i)]}",
                )
            )
    entries.sort()
    scene = {
        "token": scene_token,
        "log_token": log_token,
        "nbr_samples": len(samples),
        "first_sample_token": sample_tokens[0],
        "last_sample_token": sample_tokens[-1],
        "name": name,
        "description": result.description,
    }
    return scene, samples, instances, annotations, [e[2] for e in entries]


def _static_tables(token: _Tokens) -> dict[str, list[dict[str, Any]]]:
    return {
        "category": [{"token": token(), "name": n, "description": d} for n, d in CATEGORIES],
        "attribute": [{"token": token(), "name": n, "description": d} for n, d in ATTRIBUTES],
        "visibility": [{"token": t, "level": lvl, "description": d} for t, lvl, d in VISIBILITIES],
        "sensor": [{"token": token(), "channel": c, "modality": m} for c, m in SENSORS],
    }


# CAM_FRONT of nuScenes (scene-0061): mounting in the ego frame (x forward, y left, z up)
# and intrinsics of the 1600 x 900 images. The rotation takes camera axes (z forward,
# x right, y down) to ego axes: [w, x, y, z] = [0.5, -0.5, 0.5, -0.5].
CAM_FRONT_TRANSLATION = [1.70079118954, 0.0159456324149, 1.51095763913]
CAM_FRONT_ROTATION = [0.5, -0.5, 0.5, -0.5]
CAM_FRONT_INTRINSIC = [
    [1266.417203046554, 0.0, 816.2670197447984],
    [0.0, 1266.417203046554, 491.50706579294757],
    [0.0, 0.0, 1.0],
]
CAM_FRONT_SIZE = (1600, 900)  # width, height in pixels
EGO_FIT_KEYFRAMES = 5  # solved keyframes in each local fit of the ego track
EGO_STILL_STEP_M = 0.2  # keyframe steps shorter than this carry the last heading


def _digest_token(*parts: object) -> str:
    """A 32-hex token: md5 of the parts joined by '/'."""
    return hashlib.md5("/".join(map(str, parts)).encode()).hexdigest()


def _solve_position(points: np.ndarray, ranges: np.ndarray) -> np.ndarray | None:
    """The point e minimising sum_i (||e - p_i|| - r_i)^2, or None for < 3 points or a
    degenerate (collinear) set.

    Start: subtracting the mean of ||e||^2 - 2 p_i . e + ||p_i||^2 = r_i^2 gives the linear
    system 2 (p_i - p_mean) . e = (||p_i||^2 - mean ||p||^2) - (r_i^2 - mean r^2); then
    five Gauss-Newton steps on the range residuals.
    """
    if len(points) < 3:
        return None
    centred = points - points.mean(axis=0)
    a = 2.0 * centred
    sq = np.sum(points**2, axis=1)
    b = (sq - sq.mean()) - (ranges**2 - np.mean(ranges**2))
    if np.linalg.matrix_rank(a, tol=1e-3 * max(1.0, float(np.abs(a).max()))) < 2:
        return None
    e = np.linalg.lstsq(a, b, rcond=None)[0]
    for _ in range(5):
        diff = e - points
        dist = np.maximum(np.linalg.norm(diff, axis=1), 1e-6)
        jac = diff / dist[:, None]
        step = np.linalg.lstsq(jac, ranges - dist, rcond=None)[0]
        e = e + step
    return np.asarray(e)


def ego_track(result: SceneResult) -> tuple[np.ndarray, np.ndarray]:
    """Ego (x, y) (T, 2) and yaw (T,) at the T keyframes, recovered from the agents.

    Each annotated agent carries its simulated distance to the ego; at keyframe k the
    ego is the least-squares solution of ||e - p_i|| = d_i over the agents annotated
    there (:func:`_solve_position`, p_i the annotated box centre; keyframes with fewer
    than 3 agents, or collinear ones, stay unsolved). The track at keyframe k is then a
    polynomial in the keyframe index fitted to the EGO_FIT_KEYFRAMES solved keyframes
    nearest to k and evaluated at k: quadratic where k lies between the first and last
    of them (smoothing; exact on constant acceleration and on gentle turns), linear
    where it lies outside (constant-velocity extrapolation past the last agents).
    Fewer solved keyframes: their mean (the mean annotated position if none).
    Yaw = atan2 of the central difference of the track; where a step is shorter than
    EGO_STILL_STEP_M the ego keeps the heading of the nearest moving keyframe (0 if it
    never moves).
    """
    n_frames = len(result.times)
    points: list[list[np.ndarray]] = [[] for _ in range(n_frames)]
    ranges: list[list[float]] = [[] for _ in range(n_frames)]
    for agent in result.agents:
        for i in range(len(agent.xy)):
            points[agent.first + i].append(agent.xy[i])
            ranges[agent.first + i].append(float(agent.distance[i]))
    solved_t: list[int] = []
    solved_xy: list[np.ndarray] = []
    for k in range(n_frames):
        e = _solve_position(np.array(points[k]).reshape(-1, 2), np.array(ranges[k]))
        if e is not None:
            solved_t.append(k)
            solved_xy.append(e)
    t = np.array(solved_t, dtype=float)
    known = np.array(solved_xy).reshape(-1, 2)
    xy = np.zeros((n_frames, 2))
    if len(t) < EGO_FIT_KEYFRAMES:
        everything = [p for frame in points for p in frame]
        mean = known.mean(axis=0) if len(t) else np.mean(everything, axis=0)
        xy[:] = mean if len(t) or everything else 0.0
    else:
        for k in range(n_frames):
            near = np.sort(np.argsort(np.abs(t - k), kind="stable")[:EGO_FIT_KEYFRAMES])
            degree = 2 if t[near[0]] <= k <= t[near[-1]] else 1
            for d in range(2):
                xy[k, d] = np.polyval(np.polyfit(t[near] - k, known[near, d], degree), 0.0)
    step = np.gradient(xy, axis=0) if n_frames > 1 else np.zeros((1, 2))
    moving = np.linalg.norm(step, axis=1) >= EGO_STILL_STEP_M
    yaw = np.zeros(n_frames)
    if moving.any():
        heading = np.arctan2(step[:, 1], step[:, 0])
        idx = np.flatnonzero(moving)
        frames = np.arange(n_frames)
        yaw = heading[idx[np.argmin(np.abs(frames[:, None] - idx[None, :]), axis=1)]]
    return xy, yaw


def _sensor_records(
    scene: dict[str, Any],
    samples: list[dict[str, Any]],
    result: SceneResult,
    cam_front_sensor_token: str,
    logfile: str,
) -> tuple[dict[str, Any], list[dict[str, Any]], list[dict[str, Any]]]:
    """The scene's CAM_FRONT calibrated_sensor record, ego_pose and sample_data records
    (one key frame per sample; each ego_pose has its sample_data's token and timestamp)."""
    calibrated = {
        "token": _digest_token(scene["token"], "calibrated_sensor", "CAM_FRONT"),
        "sensor_token": cam_front_sensor_token,
        "translation": CAM_FRONT_TRANSLATION,
        "rotation": CAM_FRONT_ROTATION,
        "camera_intrinsic": CAM_FRONT_INTRINSIC,
    }
    xy, yaw = ego_track(result)
    rotation = np.round(_quaternion(yaw), 6).tolist()
    tokens = [_digest_token(scene["token"], "CAM_FRONT", k) for k in range(len(samples))]
    poses: list[dict[str, Any]] = []
    data: list[dict[str, Any]] = []
    width, height = CAM_FRONT_SIZE
    for k, sample in enumerate(samples):
        stamp = sample["timestamp"]
        poses.append(
            {
                "token": tokens[k],
                "timestamp": stamp,
                "rotation": rotation[k],
                "translation": [round(float(xy[k, 0]), 3), round(float(xy[k, 1]), 3), 0.0],
            }
        )
        data.append(
            {
                "token": tokens[k],
                "sample_token": sample["token"],
                "ego_pose_token": tokens[k],
                "calibrated_sensor_token": calibrated["token"],
                "timestamp": stamp,
                "fileformat": "jpg",
                "is_key_frame": True,
                "height": height,
                "width": width,
                "filename": f"samples/CAM_FRONT/{logfile}__CAM_FRONT__{stamp}.jpg",
                "prev": tokens[k - 1] if k else "",
                "next": tokens[k + 1] if k + 1 < len(tokens) else "",
            }
        )
    return calibrated, poses, data
