"""Reference predictors sharing the model interface: batch in, (trajectories, probabilities) out.

``BASELINES`` maps a name to a factory; :func:`get_baseline` builds one by name:

- ``constant_velocity``: the last displacement extrapolated (:class:`ConstantVelocity`)
- ``constant_velocity_heading``: the devkit's constant velocity and heading
- ``physics_oracle``: the devkit's physics oracle; it reads the ground truth and says
  so in its name, "physics oracle (uses ground truth)"
- ``lane_following``: lane centrelines at the current speed (:class:`LaneFollowing`)
- ``lstm``: the learned LSTM encoder-decoder (needs ``k``; to be trained)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from baselines.lane_following import LaneFollowing, LaneFollowingConfig
from baselines.learned import LSTMEncoderDecoder, build_learned_baseline
from baselines.physics import ConstantVelocity, ConstantVelocityHeading, PhysicsOracle
from trajbench.core.errors import ConfigError

BASELINES: dict[str, Callable[..., Any]] = {
    "constant_velocity": ConstantVelocity,
    "constant_velocity_heading": ConstantVelocityHeading,
    "physics_oracle": PhysicsOracle,
    "lane_following": LaneFollowing,
    "lstm": build_learned_baseline,
}

# Baselines that read the ground truth: never rank them beside real predictors.
ORACLES = frozenset({"physics_oracle"})


def get_baseline(name: str, **kwargs: Any) -> Any:
    """Build the baseline registered as ``name`` with ``kwargs`` for its factory."""
    if name not in BASELINES:
        raise ConfigError(f"unknown baseline {name!r}; known: {', '.join(sorted(BASELINES))}")
    return BASELINES[name](**kwargs)


__all__ = [
    "BASELINES",
    "ORACLES",
    "ConstantVelocity",
    "ConstantVelocityHeading",
    "LSTMEncoderDecoder",
    "LaneFollowing",
    "LaneFollowingConfig",
    "PhysicsOracle",
    "build_learned_baseline",
    "get_baseline",
]
