"""What every converter shares: the config, the lane map index, sample assembly, shards.

A converter reads its source and, for each sample, hands :func:`build_sample` the
target's global track on the 2 Hz grid, its neighbours, and the location's
:class:`LaneMap`; :func:`run_conversion` then writes the shards (in parallel, resumable,
atomic) and the manifest. Nothing here knows which dataset the numbers came from.

Modules: :mod:`~trajbench.converters.common.config` (settings, coordinate check),
:mod:`~trajbench.converters.common.lanes` (lane map), :mod:`~trajbench.converters.common.sample` (one row),
:mod:`~trajbench.converters.common.shards` (plan, fingerprints, shard origin) and
:mod:`~trajbench.converters.common.conversion` (running a conversion, the manifest writer),
:mod:`~trajbench.converters.common.protocol` (the :class:`Converter` protocol and its registry lookup),
:mod:`~trajbench.converters.common.collector` (the cyclic garbage collector around the large parses
and the shard workers).
"""

from trajbench.converters.common.config import (
    COORDINATE_LIMIT,
    FRAMES,
    ConvertConfig,
    check_coordinates,
)
from trajbench.converters.common.conversion import run_conversion
from trajbench.converters.common.lanes import LaneInput, LaneMap
from trajbench.converters.common.protocol import Converter, load_converter
from trajbench.converters.common.sample import NeighborBatch, NeighborTrack, build_sample
from trajbench.converters.common.shards import (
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
