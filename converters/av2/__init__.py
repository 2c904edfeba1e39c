"""Argoverse 2 motion forecasting, read natively: scenario Parquet + map archive -> shards.

``trajbench convert --source av2 ROOT --out OUT`` (:mod:`~trajbench.converters.av2.convert`).
Samples are on the AV2 grid (0.1 s; 50 observed steps, the 50th the current one; 60
future), in the schema's frames; the values equal those av2's own loaders give
(``tests/test_av2_parity.py``).

Modules: :mod:`~trajbench.converters.av2.scenario` (one scenario Parquet file, read with pyarrow
and checked), :mod:`~trajbench.converters.av2.map` (one map archive: centrelines as av2 computes
them, the drivable area), :mod:`~trajbench.converters.av2.samples` (the rows of one scenario),
:mod:`~trajbench.converters.av2.convert` (layout, streaming conversion, the :data:`CONVERTER`).
"""

from trajbench.converters.av2.convert import (
    AV2_SPLITS,
    CONVERTER,
    MANIFEST_LABEL,
    MANIFEST_SYNTHETIC_LABEL,
    SPLITS_WITHOUT_FUTURE,
    Av2Converter,
    convert_av2,
    discover,
    scenario_files,
)
from trajbench.converters.av2.map import CENTERLINE_POINTS, Av2Map, centerline, interp_arc, read_map
from trajbench.converters.av2.samples import (
    AGENT_TYPE_OF,
    SOURCE,
    TARGETS,
    scenario_rows,
    target_indices,
)
from trajbench.converters.av2.scenario import (
    CURRENT_STEP,
    OBSERVED_STEPS,
    TOTAL_STEPS,
    Av2Scenario,
    read_scenario,
)

__all__ = [
    "AGENT_TYPE_OF",
    "AV2_SPLITS",
    "CENTERLINE_POINTS",
    "CONVERTER",
    "CURRENT_STEP",
    "MANIFEST_LABEL",
    "MANIFEST_SYNTHETIC_LABEL",
    "OBSERVED_STEPS",
    "SOURCE",
    "SPLITS_WITHOUT_FUTURE",
    "TARGETS",
    "TOTAL_STEPS",
    "Av2Converter",
    "Av2Map",
    "Av2Scenario",
    "centerline",
    "convert_av2",
    "discover",
    "interp_arc",
    "read_map",
    "read_scenario",
    "scenario_files",
    "scenario_rows",
    "target_indices",
]
