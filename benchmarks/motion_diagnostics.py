"""Where synthetic and real motion differ: breakdowns behind the figures of ``motion_stats.py``.

The compared figures (:mod:`trajbench.converters.synthetic.motion`) say *that* a
distribution is off; these say *where*. Each works on the same shard rows (2 Hz,
dt = 0.5 s) for the real scenes and for synthetic dataroots:

- :func:`by_agent_type`: the all-agent figures split by neighbour type (vehicle,
  pedestrian, cyclist), each (agent, timestamp) once: share of agents, speed mean,
  stopped share (chords below ``STOPPED_MPS``), |acceleration| 90th percentile and
  |yaw rate| 90th percentile (chords of at least ``MOVING_MPS``).
- :func:`fast_target_outcomes`: targets moving at v0 >= ``FAST_MPS`` at the current
  step (v0 = ||p0 - p1|| / dt) with a full 6 s future: the share whose heading turns by
  more than ``TURN_DEG`` (current chord against the last future chord of at least
  ``MOVING_MPS``), the share that slows below ``SLOW_MPS`` at some future chord, and the
  constant-velocity 6 s error's median over those that do not slow.
- :func:`vehicle_yaw_by_speed`: neighbour vehicles' consecutive chord pairs (both at
  least ``MOVING_MPS``) by their mean speed: the share of straight pairs
  (|yaw rate| < 1e-3 rad/s, boxes on one line) and the |yaw rate| median and 90th
  percentile.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from trajbench.converters.synthetic.motion import (
    DT,
    MOVING_MPS,
    STOPPED_MPS,
    TURN_DEG,
    chord_stats,
    new_neighbours,
    target_track,
)
from trajbench.core.geometry import wrap_angle
from trajbench.schema import AGENT_TYPE_NAMES, FUTURE_STEPS, HISTORY_STEPS

FAST_MPS = 8.0
SLOW_MPS = 5.0
SPEED_BINS_MPS = (2.0, 4.0, 7.0, 10.0, 30.0)
STRAIGHT_RADPS = 1e-3

Rows = Iterable[Mapping[str, Any]]


def _neighbours(rows: Rows) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Each (scene, agent, timestamp) once: histories (n, H, 2) and masks by type code."""
    seen: set[tuple[str, str, int]] = set()
    tracks: dict[int, list[np.ndarray]] = {}
    masks: dict[int, list[np.ndarray]] = {}
    for row in rows:
        types = list(row["neighbor_type"])
        for j, history, mask in new_neighbours(row, seen):
            tracks.setdefault(int(types[j]), []).append(history)
            masks.setdefault(int(types[j]), []).append(mask)
    return {t: (np.array(tracks[t]), np.array(masks[t])) for t in tracks}


def _p(values: np.ndarray, q: float) -> float | None:
    return float(np.percentile(values, q)) if values.size else None


def by_agent_type(rows: Rows) -> dict[str, dict[str, Any]]:
    """The all-agent figures by neighbour type (see the module docstring)."""
    groups = _neighbours(rows)
    total = sum(len(t) for t, _ in groups.values())
    out: dict[str, dict[str, Any]] = {}
    for code, (tracks, masks) in sorted(groups.items()):
        c = chord_stats(tracks, masks)
        out[AGENT_TYPE_NAMES.get(code, str(code))] = {
            "agents": len(tracks),
            "share": len(tracks) / total,
            "speed_mean_mps": float(c["speed"].mean()) if c["speed"].size else None,
            "stopped_share": float(np.mean(c["speed"] < STOPPED_MPS)) if c["speed"].size else None,
            "acceleration_p90_mps2": _p(c["acceleration"], 90),
            "yaw_rate_p90_radps": _p(c["yaw_rate"], 90),
            "yaw_rate_pairs": int(c["yaw_rate"].size),
        }
    return out


def fast_target_outcomes(rows: Rows) -> dict[str, Any]:
    """What fast targets do in the next 6 s (see the module docstring)."""
    seen: set[str] = set()
    turned = slowed = 0
    kept_errors: list[float] = []
    for row in rows:
        if row["sample_id"] in seen:
            continue
        seen.add(row["sample_id"])
        track, mask = target_track(row)
        if not mask[HISTORY_STEPS - 2 :].all():  # the current chord and the whole future
            continue
        hist, fut = track[:HISTORY_STEPS], track[HISTORY_STEPS:]
        chord0 = hist[-1] - hist[-2]
        if np.linalg.norm(chord0) / DT < FAST_MPS:
            continue
        d = np.diff(np.concatenate([hist[-1:], fut]), axis=0)
        speed = np.linalg.norm(d, axis=1) / DT
        moving = d[speed >= MOVING_MPS]
        if len(moving):
            change = wrap_angle(
                np.arctan2(moving[-1, 1], moving[-1, 0]) - np.arctan2(chord0[1], chord0[0])
            )
            turned += bool(abs(change) > np.radians(TURN_DEG))
        if speed.min() < SLOW_MPS:
            slowed += 1
        else:
            pred = hist[-1] + FUTURE_STEPS * chord0
            kept_errors.append(float(np.linalg.norm(pred - fut[-1])))
    fast = slowed + len(kept_errors)
    return {
        "fast_targets": fast,
        "turn_share": turned / fast if fast else None,
        "slow_share": slowed / fast if fast else None,
        "kept_speed_cv_fde_6s_median_m": float(np.median(kept_errors)) if kept_errors else None,
        "samples": len(seen),
    }


def vehicle_yaw_by_speed(rows: Rows) -> list[dict[str, Any]]:
    """Neighbour vehicles' chord-pair |yaw rate| by speed (see the module docstring)."""
    groups = _neighbours(rows)
    if 0 not in groups:
        return []
    c = chord_stats(*groups[0])
    out = []
    for lo, hi in zip(SPEED_BINS_MPS[:-1], SPEED_BINS_MPS[1:], strict=True):
        pair_speed = c["yaw_rate_pair_speed"]
        yaw = c["yaw_rate"][(pair_speed >= lo) & (pair_speed < hi)]
        out.append(
            {
                "speed_mps": [lo, hi],
                "pairs": int(yaw.size),
                "straight_share": float(np.mean(yaw < STRAIGHT_RADPS)) if yaw.size else None,
                "yaw_rate_p50_radps": _p(yaw, 50),
                "yaw_rate_p90_radps": _p(yaw, 90),
            }
        )
    return out


def diagnostics(rows: list[Mapping[str, Any]]) -> dict[str, Any]:
    """All three breakdowns of one set of rows."""
    return {
        "by_agent_type": by_agent_type(rows),
        "fast_targets": fast_target_outcomes(rows),
        "vehicle_yaw_by_speed": vehicle_yaw_by_speed(rows),
    }


def diagnostics_table(real: Mapping[str, Any], synthetic: Mapping[str, Any]) -> str:
    """Markdown tables of :func:`diagnostics`, real beside synthetic."""

    def f(v: Any, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    lines = [
        "| agents | side | share | speed mean | stopped | \\|acc\\| p90 | \\|yaw rate\\| p90 |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for kind in sorted(set(real["by_agent_type"]) | set(synthetic["by_agent_type"])):
        for side, d in (("real", real), ("synthetic", synthetic)):
            r = d["by_agent_type"].get(kind)
            if r is None:
                continue
            lines.append(
                f"| {kind} | {side} | {r['share']:.2f} | {f(r['speed_mean_mps'], '.2f')} | "
                f"{f(r['stopped_share'], '.2f')} | {f(r['acceleration_p90_mps2'], '.2f')} | "
                f"{f(r['yaw_rate_p90_radps'], '.3f')} |"
            )
    lines += [
        "",
        f"| targets at >= {FAST_MPS:g} m/s | n | turn > {TURN_DEG:g} deg in 6 s | "
        f"slow below {SLOW_MPS:g} m/s | CV 6 s error median, not slowing |",
        "|---|---:|---:|---:|---:|",
    ]
    for side, d in (("real", real), ("synthetic", synthetic)):
        ft = d["fast_targets"]
        lines.append(
            f"| {side} | {ft['fast_targets']} | {f(ft['turn_share'], '.2f')} | "
            f"{f(ft['slow_share'], '.2f')} | {f(ft['kept_speed_cv_fde_6s_median_m'], '.1f')} m |"
        )
    lines += [
        "",
        "| vehicle chord pairs, speed | side | pairs | straight | \\|yaw rate\\| p50 | p90 |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for rb, sb in zip(real["vehicle_yaw_by_speed"], synthetic["vehicle_yaw_by_speed"], strict=True):
        for side, b in (("real", rb), ("synthetic", sb)):
            lo, hi = b["speed_mps"]
            lines.append(
                f"| {lo:g}-{hi:g} m/s | {side} | {b['pairs']} | {f(b['straight_share'], '.2f')} | "
                f"{f(b['yaw_rate_p50_radps'], '.3f')} | {f(b['yaw_rate_p90_radps'], '.3f')} |"
            )
    return "\n".join(lines)
