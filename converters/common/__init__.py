"""What every converter shares: the config, the lane map index, sample assembly, shards.

A converter reads its source and, for each sample, hands :func:`build_sample` the
target's global track on the 2 Hz grid, its neighbours, and the location's
:class:`LaneMap`; :func:`run_conversion` then writes the shards (in parallel, resumable,
atomic) and the manifest. Nothing here knows which dataset the numbers came from.

Modules: :mod:`~converters.common.config` (settings, coordinate check),
:mod:`~converters.common.lanes` (lane map), :mod:`~converters.common.sample` (one row),
:mod:`~converters.common.shards` (plan, fingerprints, shard origin) and
:mod:`~converters.common.conversion` (running a conversion, the manifest writer),
:mod:`~converters.common.protocol` (the :class:`Converter` protocol and its registry lookup).
"""

from converters.common.config import (
    COORDINATE_LIMIT,
    FRAMES,
    ConvertConfig,
    check_coordinates,
)
from converters.common.conversion import run_conversion
from converters.common.lanes import LaneInput, LaneMap
from converters.common.protocol import Converter, load_converter
from converters.common.sample import NeighborBatch, NeighborTrack, build_sample
from converters.common.shards import (
    PIN_FILE,
    SHARD_CONFIG_KEY,
    SHARD_FINGERPRINT_KEY,
    SHARD_SOURCE_KEY,
    ShardJob,
    config_text,
    fingerprint_files,
    plan_shards,
    remove_stale_temporaries,
    shard_origin,
    write_drivable_area,
)

__all__ = [
    "Converter",
    "load_converter",
    "COORDINATE_LIMIT",
    "FRAMES",
    "PIN_FILE",
    "SHARD_CONFIG_KEY",
    "SHARD_FINGERPRINT_KEY",
    "SHARD_SOURCE_KEY",
    "ConvertConfig",
    "LaneInput",
    "LaneMap",
    "NeighborBatch",
    "NeighborTrack",
    "ShardJob",
    "build_sample",
    "check_coordinates",
    "config_text",
    "fingerprint_files",
    "plan_shards",
    "remove_stale_temporaries",
    "run_conversion",
    "shard_origin",
    "write_drivable_area",
]
