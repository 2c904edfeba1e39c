"""ScenarioNet scenarios (one pickle per scenario) -> trajbench samples.

ScenarioNet (metadriverse) stores every dataset it converts (nuScenes, Waymo, nuPlan,
Argoverse 2, ...) as one pickle per scenario: a dict with ``id``, ``version``,
``length`` (steps), ``metadata``, ``tracks``, ``dynamic_map_states`` and
``map_features``, all at 10 Hz. This module reads such a folder and writes the
trajbench schema through the shared core (:func:`trajbench.converters.common.build_sample`,
:class:`~trajbench.converters.common.LaneMap`, :func:`~trajbench.converters.common.run_conversion`).

Safety
------
A pickle is code. :func:`load_pickle` uses :class:`RestrictedUnpickler`, which resolves
only the globals in :data:`ALLOWED_GLOBALS` (numpy array / dtype / scalar
reconstruction in both the numpy 1 and numpy 2 spellings, ``collections.defaultdict``
and the builtin value types) and refuses anything else with a :class:`DataError` that
names the file and the refused global, before any of it can run.

Time grid
---------
Step ``s`` is at ``0.1 s``; every 5th step from 0 is a 2 Hz keyframe (for nuScenes these
are exactly the annotated keyframes; ScenarioNet interpolated the steps in between).
A sample at keyframe step ``s`` has history steps ``s - 20, s - 15, ..., s`` (4 past
points + the current one, masked where invalid or before the scenario starts) and
future steps ``s + 5, ..., s + 60`` (12 points, 0.5 s .. 6 s). That is
``time_grid="nuscenes"`` (``--time-grid nuscenes``, the default); ``time_grid="native"``
keeps every 10 Hz step with the lengths of the source benchmark, chosen by
``metadata.dataset`` (nuScenes 21 + 60 at the keyframes, Waymo 11 + 80 and AV2 50 + 60
at ``metadata.current_time_index``): :mod:`~trajbench.converters.scenarionet.grids`. The
selection rules below read "keyframes" as the grid's points.

Which agents become samples (the nuScenes prediction rules, as far as the format allows)
-----------------------------------------------------------------------------------------
- type ``VEHICLE`` (or Waymo's ``TYPE_VEHICLE``);
- valid at the current keyframe and at all 12 future keyframes (a full 6 s future);
- not parked: the path length over its valid history and future keyframes,
  ``sum_i ||p_{i+1} - p_i||``, is at least ``min_displacement`` metres
  (:data:`DEFAULT_MIN_DISPLACEMENT` = 2.0 m). On the eight real nuScenes-mini scenes
  the candidates' path lengths have a clear gap there: parked cars' summed box jitter
  stays below about 1.75 m, while the slowest moving cars cover more than 2 m in 8 s.
  (The official split removes parked cars by hand; the attribute it used is not in
  the ScenarioNet format.)
- the ego / self-driving car (``metadata.sdc_id``) is neither a target nor a neighbour
  unless ``include_sdc=True``: nuScenes' own prediction samples and the nuScenes
  converter see only annotated agents, never the ego.

Surrounding agents: ``VEHICLE`` -> vehicle, ``PEDESTRIAN`` -> pedestrian, ``CYCLIST`` ->
cyclist (also the ``TYPE_*`` spellings); every other type (cones, barriers, ``OTHER``,
unknown names) is dropped and counted in the manifest.

``data_source`` in the manifest: ``"real nuScenes v1.0-mini via ScenarioNet"`` (dataset
nuscenes, version mini), ``"real nuScenes v1.0-trainval via ScenarioNet"``,
``"synthetic nuScenes-format dataroot via ScenarioNet"`` (``metadata.synthetic``), else
``"ScenarioNet <dataset>"``.

Ids: ``sample_id = "<object_id>_<sample_token>"``. ScenarioNet keeps no nuScenes sample
tokens, so ``sample_token = "<scenario_id>-step<s:03d>"`` and ``timestamp`` is
``metadata.ts[s]`` in microseconds since the scenario start; a file that carries
``metadata.nuscenes_sample_tokens`` / ``nuscenes_sample_timestamps`` (one per keyframe;
trajbench's exporter :mod:`trajbench.converters.scenarionet.export` writes them) keeps the real
nuScenes ids and times.

Map
---
- Lanes: every ``LANE_*`` map feature (``LANE_SURFACE_STREET``, ``LANE_FREEWAY``,
  ``LANE_SURFACE_UNSTRUCTURE``, ...) except bike lanes, centreline resampled to
  ``config.lane_resolution`` with :func:`trajbench.converters.geometry.resample_polyline`.
- Predecessors: the lanes' ``entry_lanes`` when the file stores them (Waymo, newer
  ScenarioNet); otherwise from geometry, as the nuScenes-mini files store no
  connectivity: lane A precedes lane B when A's end point lies within
  :data:`CONNECT_TOLERANCE` (0.5 m) of B's start point and the driving directions there
  differ by at most :data:`CONNECT_MAX_HEADING` (45 degrees); of several, the
  straightest continuation is kept (the schema stores one predecessor). In the real
  nuScenes files the joints coincide exactly (both come from the same arcline poses).
- Connectors (``lane_is_connector``): the format has no such flag; a lane counts as a
  connector when its type is ``LANE_SURFACE_UNSTRUCTURE`` (how ScenarioNet's nuScenes
  converter now writes lane connectors), when it has no polygon while other lanes of
  the scenario do (how the older converter, which made the shared files, wrote them:
  in those files every polygon-less lane runs from a lane's end to a lane's start),
  or when it is Waymo-``interpolating``. Otherwise False.
- Drivable area (for the off-road metric), per location, the union over its scenarios
  of: the ``LANE_*`` polygons, and the area enclosed by the closed ``boundary_<i>``
  lines with which ScenarioNet's nuScenes converter stores the outline of nuScenes'
  ``drivable_area`` (filled by the even-odd rule, so holes stay holes). A scenario with
  neither (Waymo: lanes without polygons, open road edges) gets its lane centrelines
  buffered by their half widths (``width``, else :data:`DEFAULT_LANE_HALF_WIDTH`); the
  manifest records which method each location used.

Splits
------
By scene (the scenario's ``metadata.scenario_id``): ``split_mode="auto"`` uses the
official nuScenes prediction split when every scene is a nuScenes scene (``mini_train``
/ ``mini_val`` for a ``v1.0-mini`` conversion; ``train`` / ``train_val`` / ``val`` for
trainval), and otherwise a seeded scene-level ``train`` / ``val`` split
(``split_mode="seeded"`` forces it), with ``val_fraction`` of the scenes in ``val``.
``select_fraction`` > 0 adds a third, scene-disjoint split ``train_val`` (the name the
nuScenes prediction split gives its model-selection scenes): checkpoints are chosen on
it, so the numbers reported on ``val`` are not optimistic by the selection.
``split_mode="single"`` (``--split-mode single --split NAME``) puts every scene of the
folder in the one split ``NAME`` (e.g. ``test``), for evaluating a trained model on
one's own scenarios (``trajbench evaluate --run RUN --shards OUT --split test``).

Modules
-------
- :mod:`~trajbench.converters.scenarionet.unpickler`: :func:`load_pickle`, the restricted unpickler;
- :mod:`~trajbench.converters.scenarionet.scenario`: a pickle's dict -> :class:`Scenario`;
- :mod:`~trajbench.converters.scenarionet.grids`: :class:`SampleGrid`, the nuScenes and native grids;
- :mod:`~trajbench.converters.scenarionet.lanes`: lane records and predecessors;
- :mod:`~trajbench.converters.scenarionet.drivable`: the drivable area;
- :mod:`~trajbench.converters.scenarionet.selection`: targets, neighbours, schema rows;
- :mod:`~trajbench.converters.scenarionet.splits`: :func:`assign_splits`;
- :mod:`~trajbench.converters.scenarionet.convert`: :func:`convert_scenarionet` (the folder, the manifest);
- :mod:`~trajbench.converters.scenarionet.export`: a nuScenes dataroot -> ScenarioNet pickles (not
  re-exported here: it imports the nuScenes converter).

Every public name of these modules but the exporter's is importable from
``trajbench.converters.scenarionet``.
"""

from __future__ import annotations

from trajbench.converters.scenarionet.convert import (
    CONVERTER,
    MAPPING_FILE,
    SUMMARY_FILE,
    ScenarioNetConverter,
    convert_scenarionet,
    discover_scenarios,
    options_fingerprint,
)
from trajbench.converters.scenarionet.drivable import (
    DEFAULT_LANE_HALF_WIDTH,
    OUTLINE_PREFIX,
    fill_rings_even_odd,
    scenario_drivable_area,
)
from trajbench.converters.scenarionet.grids import (
    NATIVE_RULES,
    NUSCENES_SAMPLING,
    TIME_GRIDS,
    SampleGrid,
    sample_grid,
)
from trajbench.converters.scenarionet.lanes import (
    CONNECT_MAX_HEADING,
    CONNECT_TOLERANCE,
    CONNECTOR_LANE_TYPE,
    NON_VEHICLE_LANE_TYPES,
    LaneRecord,
    build_lane_inputs,
    geometric_predecessors,
    is_vehicle_lane_type,
    lane_records,
)
from trajbench.converters.scenarionet.scenario import (
    AGENT_TYPE_OF,
    SOURCE,
    STEP_SECONDS,
    STEPS_PER_KEYFRAME,
    Scenario,
    Track,
    parse_scenario,
)
from trajbench.converters.scenarionet.selection import (
    DEFAULT_MIN_DISPLACEMENT,
    FUTURE_KEYFRAMES,
    PAST_KEYFRAMES,
    SelectionRules,
    future_steps,
    history_steps,
    sample_timestamp,
    sample_token,
    scenario_samples,
    select_targets,
)
from trajbench.converters.scenarionet.splits import SPLIT_MODES, SPLIT_NAME, assign_splits
from trajbench.converters.scenarionet.unpickler import (
    ALLOCATION_FACTOR,
    ALLOCATION_SLACK,
    ALLOWED_GLOBALS,
    RestrictedUnpickler,
    allocation_limit,
    load_pickle,
)
from trajbench.core.sources import scenarionet_manifest_label as data_source_label

__all__ = [
    "CONVERTER",
    "ScenarioNetConverter",
    "AGENT_TYPE_OF",
    "ALLOCATION_FACTOR",
    "ALLOCATION_SLACK",
    "ALLOWED_GLOBALS",
    "CONNECTOR_LANE_TYPE",
    "CONNECT_MAX_HEADING",
    "CONNECT_TOLERANCE",
    "DEFAULT_LANE_HALF_WIDTH",
    "DEFAULT_MIN_DISPLACEMENT",
    "FUTURE_KEYFRAMES",
    "LaneRecord",
    "MAPPING_FILE",
    "NATIVE_RULES",
    "NUSCENES_SAMPLING",
    "NON_VEHICLE_LANE_TYPES",
    "OUTLINE_PREFIX",
    "PAST_KEYFRAMES",
    "RestrictedUnpickler",
    "SOURCE",
    "SPLIT_MODES",
    "SPLIT_NAME",
    "STEPS_PER_KEYFRAME",
    "STEP_SECONDS",
    "SampleGrid",
    "TIME_GRIDS",
    "SUMMARY_FILE",
    "Scenario",
    "SelectionRules",
    "Track",
    "allocation_limit",
    "assign_splits",
    "build_lane_inputs",
    "convert_scenarionet",
    "data_source_label",
    "discover_scenarios",
    "fill_rings_even_odd",
    "future_steps",
    "geometric_predecessors",
    "history_steps",
    "is_vehicle_lane_type",
    "lane_records",
    "load_pickle",
    "options_fingerprint",
    "parse_scenario",
    "sample_grid",
    "sample_timestamp",
    "sample_token",
    "scenario_drivable_area",
    "scenario_samples",
    "select_targets",
]
