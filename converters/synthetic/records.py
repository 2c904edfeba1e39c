"""Table records of one scene: scene, samples, instances, annotations, prediction entries.

:func:`_scene_records` turns a simulated :class:`~converters.synthetic.traffic.SceneResult`
into v1.0 table records (tokens, chains, translations, rotations, lidar / radar points,
visibility, attributes); :func:`prediction_entries_of` is the prediction-split rule;
:func:`_static_tables` the category, attribute, visibility and sensor tables.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from converters.synthetic.names import (
    ATTRIBUTES,
    CATEGORIES,
    FUTURE_STEPS,
    PAST_STEPS,
    SENSORS,
    VISIBILITIES,
)
from converters.synthetic.network import _Tokens
from converters.synthetic.traffic import Agent, SceneResult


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
