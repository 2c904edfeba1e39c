"""The schema's constants: its version, the nuScenes grid's lengths, the agent types,
the prediction split names and the default caps of a loaded sample."""

from __future__ import annotations

from trajbench.schema.grid import NUSCENES_GRID

SCHEMA_VERSION = "2.0"
# what this trajbench reads: 1.0 shards (no time grid recorded) are on the nuScenes grid
READABLE_SCHEMA_VERSIONS = ("1.0", "2.0")
# the nuScenes grid's lengths and rate (every other grid comes from the manifest)
HISTORY_STEPS = NUSCENES_GRID.history_steps
FUTURE_STEPS = NUSCENES_GRID.future_steps
SAMPLE_RATE_HZ = NUSCENES_GRID.rate_hz
# The default caps of a loaded sample (trajbench.data.ShardDataset / collate, the training
# options, the baselines' evaluation): a shard keeps every neighbour and lane segment,
# nearest first; a batch takes the first MAX_AGENTS agents (the target included) and the
# first MAX_LANES lane segments.
MAX_AGENTS = 32
MAX_LANES = 128

AGENT_TYPES: dict[str, int] = {"vehicle": 0, "pedestrian": 1, "cyclist": 2}
AGENT_TYPE_NAMES: dict[int, str] = {v: k for k, v in AGENT_TYPES.items()}

PREDICTION_SPLITS = ("mini_train", "mini_val", "train", "train_val", "val")
