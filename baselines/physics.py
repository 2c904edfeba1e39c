"""Physics baselines on the target's history: constant velocity, the devkit's four
kinematic models, and the physics oracle.

Everything works in the batch's agent frame: the target's history
``batch.agent_history[:, 0]`` [B, H, 2] (mask ``agent_history_mask[:, 0]``), on the
batch's time grid (dt = ``batch.step_s``: 0.5 s for nuScenes, 0.1 s for AV2), oldest first, the current position last (= (0, 0)), and the current
heading along +y (the schema's ``agent`` frame, rotation = pi/2 - yaw). In a
``translate``-frame batch the heading-based models take the heading from
``Batch.heading`` (the global yaw there).

Kinematics from the history, and how they correspond to the devkit's
(``nuscenes/prediction/models/physics.py`` with ``PredictHelper``), with p0 the current,
p1 the previous and p2 the one before (only the run of consecutive valid points that
ends at the current one is used; a quantity whose points are missing is 0, as the
devkit turns its NaN into 0):

- speed v = ||p0 - p1|| / dt. Identical to the devkit's ``get_velocity_for_agent``
  (the 2D distance to the previous annotation over the time between them; the agent
  frame is a rigid motion, so distances are unchanged). One point: v = 0.
- acceleration a = (v - ||p1 - p2|| / dt) / dt. Identical to the devkit's
  ``get_acceleration_for_agent`` (difference of the current and previous speeds).
- heading psi0 = pi/2, the +y axis. Identical to the devkit, which takes the current
  annotation's yaw: the agent frame is defined by that yaw.
- yaw rate w = wrap(angle(p0 - p1) - angle(p1 - p2)) / dt, the turn between the last
  two displacement chords. The devkit differences the annotations' box yaws
  (current minus previous), which the batch does not carry. The two agree exactly on
  a constant-yaw-rate track (each chord of a circle points along the heading at its
  mid-arc, so consecutive chords differ by w * dt); in general ours measures the turn
  0.25 s earlier and is free of annotation yaw noise. A chord shorter than 1 mm has no
  direction, and then w = 0.
- dt = ``batch.step_s`` exactly (0.5 s on the nuScenes grid; the devkit uses the
  recorded timestamp difference, about 0.5 s).

Roll-outs (t_n = n * dt, n = 1..F; unit vector u(psi) = (cos psi, sin psi)):

- constant velocity (:class:`ConstantVelocity`, not a devkit model):
  x_n = p0 + t_n (p0 - p1) / dt, the last displacement extrapolated.
- constant velocity and heading (devkit ``_constant_velocity_heading_from_kinematics``):
  x_n = p0 + v t_n u(psi0).
- constant acceleration and heading (devkit ``_constant_acceleration_and_heading``):
  x_n = p0 + (v t_n + a t_n^2 / 2) u(psi0).
- constant speed and yaw rate (devkit ``_constant_speed_and_yaw_rate``):
  x_n = x_{n-1} + v dt u(psi_{n-1}), psi_n = psi_{n-1} + w dt.
- constant magnitude of acceleration and yaw rate (devkit
  ``_constant_magnitude_accel_and_yaw_rate``): x_n = x_{n-1} + v_{n-1} dt u(psi_{n-1}),
  v_n = v_{n-1} + a dt, psi_n = psi_{n-1} + w dt (speed is not clamped at 0, as in the
  devkit).

With ``heading_update="start"`` (the default: the devkit's rule) the two turning
models step along the heading at the *start* of each 0.5 s step; on a circle that
rotates the whole predicted arc by -w dt / 2 about p0 (towards the outside of the
turn). ``heading_update="midpoint"`` steps along psi_{n-1} + w dt / 2, the heading at
the middle of the step, which reproduces a constant-speed circular track exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from trajbench import schema
from trajbench.core.errors import ConfigError
from trajbench.core.geometry import wrap_angle
from trajbench.data import Batch
from trajbench.interface import Prediction

DT = schema.NUSCENES_GRID.step_s  # the default step of the numpy functions; a Batch has its own
HEADING = np.pi / 2  # the agent frame's heading: +y
MIN_CHORD_M = 1e-3
HEADING_UPDATES = ("start", "midpoint")
# The devkit's order of the physics oracle's members (its tie order too).
PHYSICS_MODELS = (
    "constant_acceleration_and_heading",
    "constant_magnitude_accel_and_yaw_rate",
    "constant_speed_and_yaw_rate",
    "constant_velocity_and_heading",
)
ORACLE_CRITERIA = ("frobenius", "ade")


@dataclass
class Kinematics:
    """Per-sample kinematic state [B] (velocity [B, 2]) estimated from the history."""

    position: np.ndarray  # [B, 2] current position p0
    velocity: np.ndarray  # [B, 2] (p0 - p1) / dt, 0 without a previous point
    speed: np.ndarray  # [B] ||p0 - p1|| / dt
    acceleration: np.ndarray  # [B] (speed - previous speed) / dt
    yaw_rate: np.ndarray  # [B] turn between the last two chords / dt
    heading: np.ndarray  # [B] pi/2 (agent frame)


def _numpy(tensor: torch.Tensor) -> np.ndarray:
    return tensor.detach().cpu().numpy()


def trailing_valid_count(mask: np.ndarray) -> np.ndarray:
    """[B]: how many consecutive valid points end at the last (current) index."""
    reversed_mask = np.asarray(mask, bool)[:, ::-1]
    run = np.cumprod(reversed_mask, axis=1)
    return run.sum(axis=1)


def history_kinematics(
    history: np.ndarray, mask: np.ndarray, dt: float = DT, heading: np.ndarray | None = None
) -> Kinematics:
    """Speed, acceleration, yaw rate and velocity from a [B, H, 2] history (see module doc).

    ``heading`` [B] is the target's heading in the history's frame (``Batch.heading``);
    None means the agent frame (+y).
    """
    history = np.asarray(history, np.float64)
    b, h, _ = history.shape
    count = trailing_valid_count(mask)
    if np.any(count < 1):
        bad = np.flatnonzero(count < 1).tolist()
        raise ValueError(f"samples {bad}: the target has no current position")
    p0 = history[:, -1]
    zeros = np.zeros_like(p0)
    p1 = history[:, -2] if h >= 2 else zeros
    p2 = history[:, -3] if h >= 3 else zeros
    has1, has2 = count >= 2, count >= 3
    chord0 = np.where(has1[:, None], p0 - p1, 0.0)
    chord1 = np.where(has2[:, None], p1 - p2, 0.0)
    length0 = np.linalg.norm(chord0, axis=1)
    length1 = np.linalg.norm(chord1, axis=1)
    speed = length0 / dt
    acceleration = np.where(has2, (length0 - length1) / dt / dt, 0.0)
    turning = has2 & (length0 >= MIN_CHORD_M) & (length1 >= MIN_CHORD_M)
    turn = wrap_angle(
        np.arctan2(chord0[:, 1], chord0[:, 0]) - np.arctan2(chord1[:, 1], chord1[:, 0])
    )
    yaw_rate = np.where(turning, turn / dt, 0.0)
    return Kinematics(
        position=p0,
        velocity=chord0 / dt,
        speed=speed,
        acceleration=acceleration,
        yaw_rate=yaw_rate,
        heading=np.full(b, HEADING) if heading is None else np.asarray(heading, np.float64),
    )


def batch_kinematics(batch: Batch) -> Kinematics:
    """The target's kinematics at the batch's own step (``batch.step_s``)."""
    heading = None if batch.heading is None else _numpy(batch.heading)
    return history_kinematics(
        _numpy(batch.target_history),
        _numpy(batch.target_history_mask),
        dt=batch.step_s,
        heading=heading,
    )


def _times(steps: int, dt: float) -> np.ndarray:
    return dt * np.arange(1, steps + 1, dtype=np.float64)


def _unit(angle: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(angle), np.sin(angle)], axis=-1)


def constant_velocity(kin: Kinematics, steps: int, dt: float = DT) -> np.ndarray:
    """x_n = p0 + t_n * velocity: [B, F, 2]."""
    t = _times(steps, dt)
    return kin.position[:, None] + t[None, :, None] * kin.velocity[:, None]


def constant_velocity_and_heading(kin: Kinematics, steps: int, dt: float = DT) -> np.ndarray:
    """x_n = p0 + v t_n u(psi0): [B, F, 2]."""
    t = _times(steps, dt)
    distance = kin.speed[:, None] * t[None]
    return kin.position[:, None] + distance[..., None] * _unit(kin.heading)[:, None]


def constant_acceleration_and_heading(kin: Kinematics, steps: int, dt: float = DT) -> np.ndarray:
    """x_n = p0 + (v t_n + a t_n^2 / 2) u(psi0): [B, F, 2]."""
    t = _times(steps, dt)[None]
    distance = kin.speed[:, None] * t + 0.5 * kin.acceleration[:, None] * t * t
    return kin.position[:, None] + distance[..., None] * _unit(kin.heading)[:, None]


def _turning_rollout(
    kin: Kinematics, steps: int, dt: float, accelerate: bool, heading_update: str
) -> np.ndarray:
    if heading_update not in HEADING_UPDATES:
        raise ConfigError(
            f"heading_update must be one of {HEADING_UPDATES}, got {heading_update!r}"
        )
    n = np.arange(steps, dtype=np.float64)[None]  # step index 0..F-1
    offset = 0.5 if heading_update == "midpoint" else 0.0
    step_heading = kin.heading[:, None] + (n + offset) * kin.yaw_rate[:, None] * dt
    step_speed = kin.speed[:, None] + (n * kin.acceleration[:, None] * dt if accelerate else 0.0)
    steps_xy = (step_speed * dt)[..., None] * _unit(step_heading)
    return kin.position[:, None] + np.cumsum(steps_xy, axis=1)


def constant_speed_and_yaw_rate(
    kin: Kinematics, steps: int, dt: float = DT, heading_update: str = "start"
) -> np.ndarray:
    """x_n = x_{n-1} + v dt u(psi_{n-1} [+ w dt / 2]), psi_n = psi_{n-1} + w dt: [B, F, 2]."""
    return _turning_rollout(kin, steps, dt, accelerate=False, heading_update=heading_update)


def constant_magnitude_accel_and_yaw_rate(
    kin: Kinematics, steps: int, dt: float = DT, heading_update: str = "start"
) -> np.ndarray:
    """As constant speed and yaw rate, with v_n = v_{n-1} + a dt: [B, F, 2]."""
    return _turning_rollout(kin, steps, dt, accelerate=True, heading_update=heading_update)


def physics_rollouts(
    kin: Kinematics, steps: int, dt: float = DT, heading_update: str = "start"
) -> np.ndarray:
    """The four devkit models, [B, 4, F, 2], in the order of :data:`PHYSICS_MODELS`."""
    return np.stack(
        [
            constant_acceleration_and_heading(kin, steps, dt),
            constant_magnitude_accel_and_yaw_rate(kin, steps, dt, heading_update),
            constant_speed_and_yaw_rate(kin, steps, dt, heading_update),
            constant_velocity_and_heading(kin, steps, dt),
        ],
        axis=1,
    )


def _repeat_modes(batch: Batch, path: np.ndarray, num_modes: int) -> Prediction:
    """One deterministic path [B, F, 2] as ``num_modes`` identical modes, uniform p.

    A one-trajectory model is reported like the devkit reports a one-mode prediction:
    every top-k metric then equals its top-1 value.
    """
    if num_modes < 1:
        raise ConfigError(f"num_modes must be >= 1, got {num_modes}")
    device = batch.future.device
    trajectories = torch.as_tensor(path, dtype=torch.float32, device=device)
    trajectories = trajectories[:, None].expand(-1, num_modes, -1, -1).contiguous()
    probabilities = torch.full((path.shape[0], num_modes), 1.0 / num_modes, device=device)
    return Prediction(trajectories=trajectories, probabilities=probabilities)


def _future_steps(batch: Batch) -> int:
    return int(batch.future.shape[1])


class ConstantVelocity:
    """The last displacement over dt, extrapolated: x_n = p0 + n (p0 - p1). No heading used."""

    name = "constant velocity"

    def predict(self, batch: Batch, num_modes: int) -> Prediction:
        path = constant_velocity(batch_kinematics(batch), _future_steps(batch), batch.step_s)
        return _repeat_modes(batch, path, num_modes)


class ConstantVelocityHeading:
    """The devkit's ``ConstantVelocityHeading``: speed ||p0 - p1|| / dt along the heading (+y)."""

    name = "constant velocity and heading"

    def predict(self, batch: Batch, num_modes: int) -> Prediction:
        path = constant_velocity_and_heading(
            batch_kinematics(batch), _future_steps(batch), batch.step_s
        )
        return _repeat_modes(batch, path, num_modes)


class PhysicsOracle:
    """The devkit's ``PhysicsOracle``: of the four physics models, the one closest to the
    ground truth. It reads ``batch.future``: an oracle, labelled so in its name.

    Criterion ``"frobenius"`` (the devkit's): the least ||X - G||_F =
    sqrt(sum_t m_t ||x_t - g_t||^2) over valid steps (a root-sum-square, so it can differ
    from the least ADE); ``"ade"``: the least masked mean error (then the oracle's minADE
    is never above any member's). Ties go to the first model in :data:`PHYSICS_MODELS`
    (the devkit's list order). The chosen path is returned as ``num_modes`` identical modes.
    """

    name = "physics oracle (uses ground truth)"
    oracle = True  # reads batch.future: report apart from real predictors

    def __init__(self, criterion: str = "frobenius", heading_update: str = "start") -> None:
        if criterion not in ORACLE_CRITERIA:
            raise ConfigError(f"criterion must be one of {ORACLE_CRITERIA}, got {criterion!r}")
        if heading_update not in HEADING_UPDATES:
            raise ConfigError(
                f"heading_update must be one of {HEADING_UPDATES}, got {heading_update!r}"
            )
        self.criterion = criterion
        self.heading_update = heading_update

    def select(self, batch: Batch) -> tuple[np.ndarray, np.ndarray]:
        """(candidates [B, 4, F, 2], chosen model index [B] into :data:`PHYSICS_MODELS`)."""
        kin = batch_kinematics(batch)
        paths = physics_rollouts(
            kin, _future_steps(batch), batch.step_s, heading_update=self.heading_update
        )
        future = _numpy(batch.future).astype(np.float64)
        mask = _numpy(batch.future_mask).astype(bool)
        if not mask.any(axis=1).all():
            bad = np.flatnonzero(~mask.any(axis=1)).tolist()
            raise ValueError(f"physics oracle: samples {bad} have no valid future step")
        errors = np.linalg.norm(paths - future[:, None], axis=-1)  # [B, 4, F]
        weights = mask[:, None, :].astype(np.float64)
        if self.criterion == "frobenius":
            cost = np.sqrt((errors**2 * weights).sum(axis=-1))
        else:
            cost = (errors * weights).sum(axis=-1) / weights.sum(axis=-1)
        return paths, np.argmin(cost, axis=1)

    def predict(self, batch: Batch, num_modes: int) -> Prediction:
        paths, choice = self.select(batch)
        best = paths[np.arange(len(choice)), choice]
        return _repeat_modes(batch, best, num_modes)
