"""The one on-disk sample schema of trajbench: versioned Parquet shards.

A package of single-purpose modules, every public name re-exported here
(``from trajbench import schema; schema.read_split(...)``):

- :mod:`trajbench.schema.grid`: the :class:`TimeGrid` (step, history and future
  steps) of a dataset, and the nuScenes, AV2 and Waymo grids;
- :mod:`trajbench.schema.constants`: the version, the nuScenes grid's lengths, the agent
  types, the split names, the loading caps;
- :mod:`trajbench.schema.precision`: the float type of a shard's coordinate columns
  (``float32``, or ``float64`` for sources compared to 1e-6 m: AV2);
- :mod:`trajbench.schema.optional`: the optional columns (heading, velocity, sizes,
  track categories, neighbours' futures, lane successors and types);
- :mod:`trajbench.schema.columns`: the columns and their Arrow and NumPy types;
- :mod:`trajbench.schema.flat`, :mod:`trajbench.schema.validation`,
  :mod:`trajbench.schema.tables`: rows -> flat buffers -> checks (:func:`validate_row`)
  -> an Arrow table (:func:`rows_to_table`);
- :mod:`trajbench.schema.rows`: the file metadata, and rows back as shaped arrays
  (:func:`reshape_row`, :func:`iter_samples`);
- :mod:`trajbench.schema.manifest`: ``manifest.json`` as the typed
  :class:`~trajbench.schema.manifest.Manifest` (also importable as ``trajbench.schema.manifest``)
  and its checked raw read :func:`read_manifest`;
- :mod:`trajbench.schema.shards`: shard files: :func:`write_shard`, the shard entries of
  the manifest and the checked reading and verification (:func:`read_split`,
  :func:`verify_split`, ...), which check the shards against the :class:`Manifest`;
- from the ground below: the atomic writers and JSON reading (:mod:`trajbench.core.io`) and
  the frame transforms (:mod:`trajbench.core.geometry`).

Every converter (nuScenes, ScenarioNet, synthetic) writes this schema and every model
reads it, so it is the contract between the two halves of the project.

Layout of a converted dataset::

    OUT/
      manifest.json               counts per split, converter config, schema version,
                                  time grid, source fingerprint
      <split>/shard-00000.parquet one row per prediction sample, zstd compressed
      maps/<location>.drivable.wkb drivable area (shapely WKB, global coordinates),
                                  for the off-road metric

One row is one sample of the prediction task: a target agent at one keyframe.
Fixed-size arrays are stored *flattened* as Parquet lists in row-major order, so any
Parquet reader (pandas, pyarrow, duckdb, polars) can read them without trajbench:

==========================  ===========  ==========================================
column                      type         meaning (shape after reshaping)
==========================  ===========  ==========================================
sample_id                   string       ``"<instance_token>_<sample_token>"``
split                       string       prediction split name
source                      string       ``nuscenes`` | ``scenarionet`` | ...
scene_name                  string       e.g. ``scene-0061``
location                    string       map name, e.g. ``singapore-onenorth``
instance_token              string       target instance
sample_token                string       keyframe
timestamp                   int64        keyframe time, microseconds
frame                       string       ``agent`` (heading along +y) | ``translate``
origin_x, origin_y          float64      target's current global position (m)
origin_yaw                  float64      target's current global heading (rad)
rotation                    float64      theta with local = R(theta) @ (global - origin);
                                         ``pi/2 - yaw`` in the agent frame, 0 otherwise
target_history              list<f32>    [H, 2], oldest first, current last (= 0, 0)
target_history_mask         list<bool>   [H] True where a past point exists
target_future               list<f32>    [F, 2], step .. F * step seconds ahead
target_future_mask          list<bool>   [F]
target_type                 int8         agent type code (see AGENT_TYPES)
neighbor_count              int32        N surrounding agents
neighbor_id                 list<str>    [N] instance tokens
neighbor_type               list<int8>   [N] type codes
neighbor_history            list<f32>    [N, H, 2] same time grid as the target
neighbor_history_mask       list<bool>   [N, H]
lane_count                  int32        L lane segments
lane_points                 list<f32>    [L, P, 2] segment centreline points
lane_point_mask             list<bool>   [L, P]
lane_token                  list<str>    [L] source lane / connector token
lane_is_connector           list<bool>   [L] lane connector (intersection)
lane_has_predecessor        list<bool>   [L] the paper's predecessor indicator
lane_predecessor            list<i32>    [L] index of the predecessor segment, -1 none
lane_label                  list<i32>    [F] nearest segment per future step, -1 none
==========================  ===========  ==========================================

H and F are the history steps (current included) and future steps of the folder's
time grid (:mod:`trajbench.schema.grid`: nuScenes 0.5 s, 5, 12; AV2 0.1 s, 50, 60),
recorded in the manifest's ``time_grid`` and in every shard's file metadata; a schema
1.0 folder is on the nuScenes grid. P = the ``lane_segment_points`` value stored in the
file metadata and the manifest. Masked positions hold 0. The optional columns of
schema 2.0 (:mod:`trajbench.schema.optional`) follow these, in a shard whose source
has them.

The ``list<f32>`` columns hold ``float64`` in a folder whose manifest records
``float_type: float64`` (:mod:`trajbench.schema.precision`: AV2, compared to 1e-6 m
anywhere in a scene); readers keep the stored type, the loader hands models float32.

Global coordinates are recovered with ``global = R(-rotation) @ local + origin``
(see :func:`to_global`).

Integrity (:mod:`trajbench.schema.shards`)
-------------------------------------------
Each shard's Parquet key-value metadata holds the schema version, the source
fingerprint and the converter config it was made from; ``manifest.json`` (written last,
the commit point of a conversion) lists every shard with its rows, bytes and sha256
(``shards: {split: [{file, rows, bytes, sha256}]}``). Every reader goes through
:func:`read_split_columns` / :func:`open_shard`, which refuse with a one-line
:class:`DataError` naming the file: a shard missing from or not listed in the manifest,
a size or footer row count that differs from it, an unreadable (truncated, empty,
foreign) Parquet file, a wrong schema version or missing columns, a total that differs
from ``splits[split].samples``, and NaN / infinite coordinates. :func:`verify_split`
(``trajbench inspect --verify``) also recomputes every sha256.
"""

from __future__ import annotations

# the sample frame's transforms: schema.to_local / schema.to_global
from trajbench.core.geometry import (
    rotation_matrix,
    to_global,
    to_local,
)

# the atomic writers and JSON reading, for every caller that imports them from here
from trajbench.core.io import (
    atomic_path,
    atomic_write_bytes,
    atomic_write_json,
    default_file_mode,
    file_sha256,
    read_json,
)
from trajbench.schema.columns import (
    ARROW_SCHEMA,
    COLUMNS,
    FLOAT_COLUMNS,
    arrow_schema,
    schema_with,
)
from trajbench.schema.constants import (
    AGENT_TYPE_NAMES,
    AGENT_TYPES,
    FUTURE_STEPS,
    HISTORY_STEPS,
    MAX_AGENTS,
    MAX_LANES,
    PREDICTION_SPLITS,
    READABLE_SCHEMA_VERSIONS,
    SAMPLE_RATE_HZ,
    SCHEMA_VERSION,
)
from trajbench.schema.grid import AV2_GRID, NUSCENES_GRID, WAYMO_GRID, TimeGrid
from trajbench.schema.manifest import read_manifest
from trajbench.schema.optional import (
    LANE_TYPES,
    OPTIONAL_COLUMNS,
    OPTIONAL_SCHEMA,
    TRACK_CATEGORIES,
)
from trajbench.schema.precision import DEFAULT_FLOAT_TYPE, FLOAT_TYPES
from trajbench.schema.rows import (
    file_metadata,
    float_type_of,
    iter_samples,
    lane_segment_points_of,
    reshape_row,
    time_grid_of,
)
from trajbench.schema.shards import (
    check_finite,
    open_shard,
    read_shard,
    read_split,
    read_split_columns,
    shard_paths,
    shard_record,
    split_row_count,
    split_shards,
    verify_split,
    write_shard,
)
from trajbench.schema.tables import rows_to_table
from trajbench.schema.validation import validate_row, validate_rows

__all__ = [
    "AV2_GRID",
    "DEFAULT_FLOAT_TYPE",
    "FLOAT_TYPES",
    "arrow_schema",
    "float_type_of",
    "validate_rows",
    "LANE_TYPES",
    "NUSCENES_GRID",
    "OPTIONAL_COLUMNS",
    "OPTIONAL_SCHEMA",
    "READABLE_SCHEMA_VERSIONS",
    "TRACK_CATEGORIES",
    "TimeGrid",
    "WAYMO_GRID",
    "schema_with",
    "time_grid_of",
    "AGENT_TYPES",
    "AGENT_TYPE_NAMES",
    "ARROW_SCHEMA",
    "COLUMNS",
    "FLOAT_COLUMNS",
    "FUTURE_STEPS",
    "HISTORY_STEPS",
    "MAX_AGENTS",
    "MAX_LANES",
    "PREDICTION_SPLITS",
    "SAMPLE_RATE_HZ",
    "SCHEMA_VERSION",
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_json",
    "check_finite",
    "default_file_mode",
    "file_metadata",
    "file_sha256",
    "iter_samples",
    "lane_segment_points_of",
    "open_shard",
    "read_json",
    "read_manifest",
    "read_shard",
    "read_split",
    "read_split_columns",
    "reshape_row",
    "rotation_matrix",
    "rows_to_table",
    "shard_paths",
    "shard_record",
    "split_row_count",
    "split_shards",
    "to_global",
    "to_local",
    "validate_row",
    "verify_split",
    "write_shard",
]
