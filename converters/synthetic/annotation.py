"""How an annotator boxes a simulated agent: anchor keyframes, interpolation between them.

Real nuScenes tracks (as the converted real scenes show) are not independent noisy
samples of the motion: runs of consecutive boxes lie exactly on a straight line (the
boxes between two hand-placed ones were interpolated), spaced in proportion to the
keyframes' time steps (interpolated in time, so a keyframe a lidar sweep off the 2 Hz
grid, :mod:`~trajbench.converters.synthetic.keyframes`, sits off the even spacing), and
the hand-placed boxes carry decimetre-level error. :func:`annotate` does the same to a
simulated track (true positions ``xy`` (n, 2), headings ``yaw`` (n,) at ``times``):

- a standing agent (parked car, static object) keeps one box for its whole track with
  probability ``FIXED_BOX_PROBABILITY``; otherwise it is annotated like a moving one
  with its kind's ``ANCHOR_NOISE_M``;
- a moving agent's anchors are its first and last keyframes and every keyframe in
  between with probability ``ANCHOR_PROBABILITY``; an anchor's box is the true one
  moved by N(0, ``ANCHOR_NOISE_M``^2) in x and y and turned by N(0, ``YAW_NOISE_RAD``^2);
  a keyframe between anchors a < k < b gets
  p_k = p_a + (t_k - t_a) / (t_b - t_a) (p_b - p_a) (and the same for the unwrapped
  heading): linear in time;
- a moving agent slower than ``HOLD_SPEED_MPS`` keeps the box it had when it stopped.
"""

from __future__ import annotations

import numpy as np

ANCHOR_PROBABILITY = 0.58
# anchor box error (along the track, across it) in metres, by kind of agent
ANCHOR_NOISE_M: dict[str, tuple[float, float]] = {
    "vehicle": (0.15, 0.04),
    "cyclist": (0.1, 0.04),
    "pedestrian": (0.05, 0.05),
    "parked": (0.03, 0.03),
    "static": (0.03, 0.03),
}
YAW_NOISE_RAD = 0.01
FIXED_BOX_PROBABILITY = 0.8
STANDING_KINDS = ("parked", "static")
HOLD_SPEED_MPS = 0.2  # a moving agent slower than this keeps its box (see annotate)


def annotate(
    xy: np.ndarray,
    yaw: np.ndarray,
    times: np.ndarray,
    kind: str,
    rng: np.random.Generator,
    speed: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Annotated positions (n, 2) and headings (n,) of a track seen at ``times`` (n,)
    (see the module docstring)."""
    n = len(xy)
    standing = kind in STANDING_KINDS
    if standing and rng.random() < FIXED_BOX_PROBABILITY:
        return np.array(xy, dtype=float), np.array(yaw, dtype=float)
    along, across = ANCHOR_NOISE_M[kind]
    anchor = rng.random(n) < ANCHOR_PROBABILITY
    anchor[0] = anchor[-1] = True
    idx = np.flatnonzero(anchor)
    heading = np.asarray(yaw, dtype=float)[idx]
    e_along = rng.normal(0.0, along, len(idx))
    e_across = rng.normal(0.0, across, len(idx))
    noisy_xy = xy[idx] + np.stack(
        [
            e_along * np.cos(heading) - e_across * np.sin(heading),
            e_along * np.sin(heading) + e_across * np.cos(heading),
        ],
        axis=1,
    )
    noisy_yaw = np.unwrap(heading) + rng.normal(0.0, YAW_NOISE_RAD, len(idx))
    t = np.asarray(times, dtype=float)
    out_xy = np.stack(
        [np.interp(t, t[idx], noisy_xy[:, 0]), np.interp(t, t[idx], noisy_xy[:, 1])], axis=1
    )
    out_yaw = np.interp(t, t[idx], noisy_yaw)
    if speed is not None:
        held = _held_from(np.asarray(speed, dtype=float) < HOLD_SPEED_MPS)
        out_xy, out_yaw = out_xy[held], out_yaw[held]
    return out_xy, out_yaw


def _held_from(standing: np.ndarray) -> np.ndarray:
    """(n,) index of the box each keyframe shows: inside a run of standing keyframes the
    run's first box, else its own (an annotator leaves a waiting car's box where it is)."""
    out = np.arange(len(standing))
    for i in range(1, len(standing)):
        if standing[i] and standing[i - 1]:
            out[i] = out[i - 1]
    return out
