"""nuScenes dataroot -> trajbench shards, one sample per official prediction-split entry.

The steps, one module each: :mod:`~trajbench.converters.nuscenes.tables` reads and cross-checks the
six metadata tables (and maps categories to agent types);
:mod:`~trajbench.converters.nuscenes.split_plan` resolves a prediction split's entries to target
annotations; :mod:`~trajbench.converters.nuscenes.chains` walks each annotation's past and future
(the devkit's ``PredictHelper`` rule); :mod:`~trajbench.converters.nuscenes.extraction` turns a
shard job into rows and checks the values read; :mod:`~trajbench.converters.nuscenes.convert`
(:func:`convert_nuscenes`) runs it all and writes the manifest's nuScenes fields. Each
module's docstring states its rules. The map files are read by
:mod:`trajbench.converters.nuscenes_map`; the official scene lists by :mod:`trajbench.core.splits`.
"""

from trajbench.converters.nuscenes.chains import (
    BUFFER_SECONDS,
    FUTURE_SECONDS,
    KEYFRAME_HZ,
    PAST_SECONDS,
    follow_chain,
    history_indices,
)
from trajbench.converters.nuscenes.convert import (
    CONVERTER,
    NuScenesConverter,
    convert_nuscenes,
    data_source_of,
)
from trajbench.converters.nuscenes.extraction import QUATERNION_TOLERANCE, SOURCE
from trajbench.converters.nuscenes.split_plan import (
    MINI_SPLITS,
    PREDICTION_FILE,
    TRAINVAL_SPLITS,
    VERSIONS,
    AnnotationLookup,
    SplitPlan,
    home_splits,
    official_split_scenes,
    plan_split,
    read_prediction_file,
    resolve_splits,
)
from trajbench.converters.nuscenes.tables import (
    TABLES,
    NuScenesTables,
    agent_type_of_category,
    read_tables,
)
from trajbench.core.sources import SYNTHETIC_MARKER
from trajbench.core.splits import SCENE_SPLITS_FILE

__all__ = [
    "CONVERTER",
    "NuScenesConverter",
    "BUFFER_SECONDS",
    "FUTURE_SECONDS",
    "KEYFRAME_HZ",
    "MINI_SPLITS",
    "PAST_SECONDS",
    "PREDICTION_FILE",
    "QUATERNION_TOLERANCE",
    "SCENE_SPLITS_FILE",
    "SOURCE",
    "SYNTHETIC_MARKER",
    "TABLES",
    "TRAINVAL_SPLITS",
    "VERSIONS",
    "AnnotationLookup",
    "NuScenesTables",
    "SplitPlan",
    "agent_type_of_category",
    "convert_nuscenes",
    "data_source_of",
    "follow_chain",
    "history_indices",
    "home_splits",
    "official_split_scenes",
    "plan_split",
    "read_prediction_file",
    "read_tables",
    "resolve_splits",
]
