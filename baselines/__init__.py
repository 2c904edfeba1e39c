"""Reference predictors sharing the model interface: batch in, (trajectories, probabilities) out.

``BASELINES`` maps a name to a factory; :func:`get_baseline` builds one by name:

- ``constant_velocity``: the last displacement extrapolated (:class:`ConstantVelocity`)
- ``constant_velocity_heading``: the devkit's constant velocity and heading
- ``physics_oracle``: the devkit's physics oracle; it reads the ground truth and says
  so in its name, "physics oracle (uses ground truth)"
- ``lane_following``: lane centrelines at the current speed (:class:`LaneFollowing`)
- ``lstm``: the learned LSTM encoder-decoder (needs ``k``; to be trained)

A baseline of your own takes the same path as a plug-in model (docs/extending.md): name
it ``package.module:factory`` or register it as an entry point of the group
:data:`PLUGIN_GROUP` (``trajbench.baselines``); ``factory()`` returns a predictor
(``name`` and ``predict(batch, k) -> Prediction``; ``oracle = True`` if it reads the
ground truth).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from trajbench.baselines.lane_following import LaneFollowing, LaneFollowingConfig
from trajbench.baselines.learned import LSTMEncoderDecoder, build_learned_baseline
from trajbench.baselines.physics import ConstantVelocity, ConstantVelocityHeading, PhysicsOracle
from trajbench.core.errors import ConfigError
from trajbench.core.plugins import load_factory

BASELINES: dict[str, Callable[..., Any]] = {
    "constant_velocity": ConstantVelocity,
    "constant_velocity_heading": ConstantVelocityHeading,
    "physics_oracle": PhysicsOracle,
    "lane_following": LaneFollowing,
    "lstm": build_learned_baseline,
}

# Baselines that read the ground truth: never rank them beside real predictors.
ORACLES = frozenset({"physics_oracle"})


PLUGIN_GROUP = "trajbench.baselines"


def plugin_baseline(name: str) -> Callable[..., Any] | None:
    """The factory of a plug-in baseline: ``package.module:factory`` or an entry point of
    :data:`PLUGIN_GROUP` named ``name`` (None: neither; a module that does not import is
    a ConfigError)."""
    return load_factory(name, PLUGIN_GROUP, f"baseline {name}")


def get_baseline(name: str, **kwargs: Any) -> Any:
    """Build the baseline registered as ``name`` (or the plug-in so named) with ``kwargs``
    for its factory."""
    factory = BASELINES.get(name) or plugin_baseline(name)
    if factory is None:
        raise ConfigError(
            f"unknown baseline {name!r}; known: {', '.join(sorted(BASELINES))}, or your own "
            "as package.module:factory (docs/extending.md)"
        )
    return factory(**kwargs)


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
    "plugin_baseline",
]
