"""Bootstrap confidence intervals for benchmark means: scenes x samples x seeds.

Setting. A model evaluated with seeds s = 1..S on samples i = 1..N gives per-sample
errors ``e[s, i]`` (for example minADE_5 of sample i for the run with seed s). A
deterministic baseline has one row, broadcast over the seeds of what it is compared
with. Each sample may carry the scene it was cut from: scene c = 1..C holds the n_c
samples ``M_c`` (sum_c n_c = N). Samples of one scene share the road, the traffic and
often the agents, so they are not independent; the scene is the unit that a claim
about new scenes must resample.

Paired difference (:func:`paired_bootstrap`). For a variant V against the full model
F, ``d[s, i] = e_V[s, i] - e_F[s, i]`` (the same seed s, the same sample i). Resample
b = 1..B draws

- seed indices ``S*_b``: S of them, uniformly with replacement from 1..S;
- with scenes (three levels): scene indices ``C*_b``, C of them, uniformly with
  replacement from 1..C; then, for every drawn scene c (a scene drawn twice is drawn
  twice), n_c samples uniformly with replacement from its own members ``M_c``; the
  multiset ``I*_b`` is every drawn scene's drawn samples together, of size
  ``N*_b = sum_{c in C*_b} n_c``;
- without scenes (two levels, every sample its own scene): ``I*_b`` is N sample
  indices uniformly with replacement from 1..N, ``N*_b = N``;

one draw used for both models, which is what makes it paired, and computes::

    delta*_b = (1/S) sum_{s in S*_b} (1/N*_b) sum_{i in I*_b} (e_V[s, i] - e_F[s, i])

(the resampled mean over samples, so a scene weighs by its size, as in the point
estimate). The 95 % interval is [q_2.5, q_97.5] of {delta*_b}, b = 1..B
(``numpy.percentile``, linear interpolation). The point estimate is the plain mean of
d over all seeds and samples. Resampling the scenes makes the interval cover
scene-to-scene variation (what a new scene would do); the samples within a scene and
the seeds add within-scene and training variation. With one sample per scene the
three-level scheme is the two-level one.

One model (:func:`bootstrap_mean`): the same scheme with ``d = e``, an interval of the
mean itself (the few-shot bands).

Random draws. ``rng = numpy.random.default_rng(seed)``; first all seed indices,
``rng.integers(0, S, size=(B, S))``. Without scenes, then all sample indices,
``rng.integers(0, N, size=(B, N))``; row b of each is resample b. With scenes (their
labels sorted; a scene's members in column order), then all scene indices
``rng.integers(0, C, size=(B, C))``, then for b = 1..B in turn ``u = rng.random(N*_b)``,
and the j-th draw inside the k-th drawn scene c is member ``floor(u * n_c)`` of ``M_c``
(u taken in order, scene after scene). So a result is a function of (values, scenes,
B, seed) alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from trajbench.core.arrays import NDArrayAny
from trajbench.core.errors import ConfigError

DEFAULT_RESAMPLES = 1000
MIN_RESAMPLES = 100
DEFAULT_SEED = 0
LEVEL = 0.95
_CHUNK_VALUES = 4_000_000  # floats gathered at once (about 32 MB)


@dataclass(frozen=True)
class Interval:
    """A bootstrap estimate: ``estimate`` with its ``low``/``high`` percentile bounds.

    ``excludes_zero`` is True when 0 lies outside [low, high] (a difference that the
    resampling says is not zero at this level)."""

    estimate: float
    low: float
    high: float
    level: float = LEVEL
    resamples: int = DEFAULT_RESAMPLES
    seeds: int = 1
    samples: int = 0
    scenes: int | None = None  # scenes resampled; None: samples resampled as independent

    @property
    def excludes_zero(self) -> bool:
        return self.low > 0.0 or self.high < 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "estimate": self.estimate,
            "low": self.low,
            "high": self.high,
            "level": self.level,
            "resamples": self.resamples,
            "seeds": self.seeds,
            "samples": self.samples,
            "scenes": self.scenes,
            "excludes_zero": self.excludes_zero,
        }


def check_resamples(resamples: int) -> int:
    """``resamples`` as an int; :class:`ConfigError` below :data:`MIN_RESAMPLES`."""
    if isinstance(resamples, bool) or int(resamples) != resamples:
        raise ConfigError(f"bootstrap count must be an integer, got {resamples!r}")
    if resamples < MIN_RESAMPLES:
        raise ConfigError(f"bootstrap count must be >= {MIN_RESAMPLES}, got {resamples}")
    return int(resamples)


def _matrix(values: Any, name: str) -> NDArrayAny:
    array = np.asarray(values, dtype=np.float64)
    if array.ndim == 1:
        array = array[None, :]
    if array.ndim != 2 or array.shape[0] < 1 or array.shape[1] < 1:
        raise ValueError(f"{name} must be [seeds, samples] with both >= 1, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains non-finite values")
    return array


def scene_groups(scenes: Any, samples: int) -> list[NDArrayAny]:
    """The column indices of every scene (labels sorted), each in column order.

    ``scenes`` is one label per sample (length ``samples``); ValueError otherwise."""
    labels = np.asarray(scenes, dtype=object)
    if labels.ndim != 1 or len(labels) != samples:
        raise ValueError(f"scenes must give one label per sample ({samples}), got {labels.shape}")
    if any(label is None for label in labels):
        raise ValueError("scenes contains a missing label")
    text = labels.astype(str)
    return [np.flatnonzero(text == name) for name in sorted(set(text.tolist()))]


def resample_means(
    values: Any, resamples: int, seed: int = DEFAULT_SEED, scenes: Any = None
) -> NDArrayAny:
    """The B resampled means of ``values`` [S, N] (see the module docstring), shape [B];
    ``scenes`` (one label per sample) adds the scene level."""
    d = _matrix(values, "values")
    resamples = check_resamples(resamples)
    s, n = d.shape
    rng = np.random.default_rng(seed)
    seed_index = rng.integers(0, s, size=(resamples, s))
    out = np.empty(resamples, dtype=np.float64)
    if scenes is not None:
        groups = scene_groups(scenes, n)
        sizes = np.array([len(g) for g in groups])
        members = np.concatenate(groups)  # scene after scene
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        scene_index = rng.integers(0, len(groups), size=(resamples, len(groups)))
        for b in range(resamples):
            drawn = scene_index[b]
            counts = sizes[drawn]
            u = rng.random(int(counts.sum()))
            within = np.floor(u * np.repeat(counts, counts)).astype(np.int64)
            columns = members[np.repeat(starts[drawn], counts) + within]
            per_seed = d[:, columns].mean(axis=1)  # [S]
            out[b] = per_seed[seed_index[b]].mean()
        return out
    sample_index = rng.integers(0, n, size=(resamples, n))
    chunk = max(1, _CHUNK_VALUES // (s * n))
    for start in range(0, resamples, chunk):
        rows = slice(start, start + chunk)
        # row means over the resampled samples, for every seed: [S, b]
        per_seed = d[:, sample_index[rows]].mean(axis=-1)
        picked = np.take_along_axis(per_seed.T, seed_index[rows], axis=1)  # [b, S]
        out[rows] = picked.mean(axis=1)
    return out


def _interval(
    d: NDArrayAny, resamples: int, seed: int, level: float, scenes: Any = None
) -> Interval:
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    means = resample_means(d, resamples, seed, scenes)
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(means, [tail, 100.0 - tail])
    return Interval(
        estimate=float(d.mean()),
        low=float(low),
        high=float(high),
        level=level,
        resamples=int(resamples),
        seeds=int(d.shape[0]),
        samples=int(d.shape[1]),
        scenes=None if scenes is None else len(scene_groups(scenes, d.shape[1])),
    )


def paired_bootstrap(
    variant: Any,
    reference: Any,
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
    level: float = LEVEL,
    scenes: Any = None,
) -> Interval:
    """Interval of mean(e_V - e_F) by the paired bootstrap (module docstring): three
    levels (scenes, samples within them, seeds) when ``scenes`` gives each sample's
    scene, else two (samples, seeds).

    ``variant`` and ``reference`` are [S, N] (rows = seeds in the same order, columns =
    the same samples in the same order) or [1, N] / [N] for a deterministic predictor,
    broadcast over the other's seeds. Raises ``ValueError`` when the shapes cannot be
    paired, :class:`ConfigError` for ``resamples`` < 100.
    """
    v, f = _matrix(variant, "variant"), _matrix(reference, "reference")
    if v.shape[1] != f.shape[1]:
        raise ValueError(f"variant has {v.shape[1]} samples, reference {f.shape[1]}; pair them")
    if v.shape[0] != f.shape[0] and 1 not in (v.shape[0], f.shape[0]):
        raise ValueError(
            f"variant has {v.shape[0]} seeds, reference {f.shape[0]}; pair the same seeds"
        )
    return _interval(v - f, resamples, seed, level, scenes)


def bootstrap_mean(
    values: Any,
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
    level: float = LEVEL,
    scenes: Any = None,
) -> Interval:
    """Interval of the mean of ``values`` [S, N] (or [N]) by the bootstrap of the module
    docstring (with the scene level when ``scenes`` labels each sample)."""
    return _interval(_matrix(values, "values"), resamples, seed, level, scenes)


def format_interval(interval: Interval, decimals: int = 3, signed: bool = True) -> str:
    """``+0.123 [+0.050, +0.201]`` (``signed``: always with a sign, for differences)."""

    def number(x: float) -> str:
        if not math.isfinite(x):
            return "nan"
        return f"{x:+.{decimals}f}" if signed else f"{x:.{decimals}f}"

    return f"{number(interval.estimate)} [{number(interval.low)}, {number(interval.high)}]"
