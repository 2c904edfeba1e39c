"""Synthetic nuScenes dataroots in the real on-disk format (`trajbench synth`).

:func:`write_dataroot` writes, for a seed, a complete dataroot that the official devkit
(nuscenes-devkit 1.2.0) loads: the 13 v1.0 tables, map expansion v1.3 JSON for every
location used, empty semantic-prior map files, and ``maps/prediction/prediction_scenes.json``.
Same seed, same options -> byte-identical files.

World model
-----------
Each location (the four nuScenes map names) holds one road network, built from the seed:
a jittered grid of signalised intersections, rotated by up to 45 degrees, joined by two-way streets
with 2 or 3 lanes per direction (Singapore drives on the left, Boston on the right).
Streets between intersections are straight or carry an S-bend (two opposite arcs of one
radius); the stubs at the grid boundary may carry a 35-70 degree curve. Every
intersection has straight, near-turn (from the curbside lane) and far-turn (from the
innermost lane) lane connectors whose centrelines are a straight piece and a 90 degree
arc. Lanes are parallel offsets of their street's reference line, so every lane and
connector is an exact list of straights and arcs, written as ``arcline_path_3`` records
(shape letters: L = left arc, R = right arc, S = straight; ``radius`` 999.999 for a
record without arcs; ``segment_length`` = the lengths of the three pieces).

Scenes
------
A scene watches one intersection through an ego vehicle that drives through it (the ego
is simulated but, as in nuScenes, not annotated). Vehicles are simulated with the
intelligent driver model on lane routes (upstream lane -> approach lane -> connector ->
exit lane -> ...): cruise speeds vary per vehicle, they slow for curves and turns, queue
behind a leader, stop for red lights at the stop line and for random yield events, and
some change lanes. Parked vehicles sit on the road shoulders, pedestrians
(``human.pedestrian.adult`` / ``child``) walk along sidewalks and over crossings, a few
cyclists (``vehicle.bicycle``) ride near the curb. Agents are taken in priority order
(ego, queued vehicles, lane changers, cyclists, parked cars, pedestrians) and one whose
box would overlap an agent already kept, at any keyframe, is dropped: no two annotated
boxes overlap. An agent is annotated at the keyframes where it is within its sensing
radius of the ego (its longest such run; 60-140 m for a vehicle, as far out as the real
scenes annotate moving vehicles), so agents enter and leave mid-scene and some
histories are shorter than 2 s. Boxes are placed as an annotator
would (:mod:`~trajbench.converters.synthetic.annotation`): hand-placed anchor keyframes with
decimetre error along the track, linear interpolation between them, one box for most
standing objects. Drivers' desired speeds drift slowly around the allowed one. Keyframes are
on a 20 Hz lidar's 2 Hz grid: timestamp_k = start + k * 0.5 s + 50 ms * o_k + e_k with
o_k in {-1, 0, 1} (a sweep off, about 10 % of keyframes, in short runs) and
|e_k| <= 0.5 ms (:mod:`~trajbench.converters.synthetic.keyframes`), so 12 steps span at
most 6.101 s (< 6 s + 0.15 s) and 4 steps at most 2.101 s (< 2 s + 0.15 s); a box
between two anchors is interpolated in time, as the real annotations are.

Density
-------
``light`` (the default, :class:`SynthConfig`'s values) keeps dataroots small and fast:
about 11 annotations per keyframe on a 5 x 5 block of intersections in the middle of each
canvas. ``realistic`` (:func:`density_config`) matches real v1.0-trainval: about 35
annotations per keyframe in its category mix (cars, trucks, buses, trailers, motorcycles,
bicycles, pedestrians, and barriers / cones / other static objects with no attribute),
most vehicles parked (on the shoulders and in a car park beside one street), so that
prediction entries per keyframe (about 1.5) and track lengths (about 18-20 keyframes)
are like the real ones too; its maps are city grids (120-150 m blocks) that cover the
real canvases. ``SYNTHETIC_STATS.json`` records what was written beside the real figures
(:data:`REAL_TRAINVAL`).

Prediction split
----------------
``prediction_scenes.json`` lists, per scene, ``<instance>_<sample>`` for every annotation
of a ``vehicle.*`` instance that has 12 next annotations (6 s of future) and is not
stationary. Stationarity rule: with p_i the annotation's written translation (x, y) and
p_j the translations of the up to 4 previous and the 12 next annotations of the same
instance, the entry is left out iff max_j ||p_j - p_i|| < 1.0 m (parked vehicles, and
vehicles that wait through the whole 8 s window). Entries may have fewer than 4 past
annotations.

Files beside the devkit's
-------------------------
``SYNTHETIC.json`` at the dataroot root records the generator, options and counts (no
paths); ``trajbench.converters.nuscenes`` reads it to label a dataroot as synthetic.

Scene names
-----------
Official nuScenes names (``nuscenes_scene_splits.json``, from the devkit), taken in a
fixed priority order so that ``--scenes N`` gives the first N of one list: for
v1.0-trainval scene-0061 (mini_train and the first 200 of train, i.e. ``train_val``),
scene-0103 (mini_val, val), scene-0655 (mini_train, train after the first 200), then
the rest of official train[:200], train[200:] and val interleaved in proportion
200 : 500 : 150, each in official order. So N >= 3 already puts scenes in all five
prediction splits, and N = 850 uses every train and val scene. v1.0-mini uses the ten
mini scenes (0061, 0103, 0655 first). A scene's agents and tokens depend only on the seed
and its place in that list (its log and start time also on N).

Motion
------
:mod:`~trajbench.converters.synthetic.motion` measures how agents move on converted shards (speed,
|longitudinal acceleration|, |yaw rate|, stopped and turning-at-junction fractions, the
constant-velocity 6 s error), the same way for a synthetic dataroot and for the real
nuScenes-mini scenes (``real_motion_stats.json``); ``trajbench synth`` stores both and
their comparison in ``SYNTHETIC_STATS.json`` (``motion``), and
``benchmarks/motion_stats.py`` prints them. The driver and annotation parameters were
chosen on these statistics alone.

Modules
-------
:mod:`~trajbench.converters.synthetic.names` (versions, tables, files, locations, vocabulary,
scene names and splits), :mod:`~trajbench.converters.synthetic.config` (options, densities, real
figures), :mod:`~trajbench.converters.synthetic.paths` (straights and arcs),
:mod:`~trajbench.converters.synthetic.network` (road network records),
:mod:`~trajbench.converters.synthetic.road_map` (building a location's network),
:mod:`~trajbench.converters.synthetic.map_json` (map expansion JSON),
:mod:`~trajbench.converters.synthetic.traffic` (routes, driver model, walks),
:mod:`~trajbench.converters.synthetic.annotation` (boxes as annotated),
:mod:`~trajbench.converters.synthetic.motion` (motion statistics),
:mod:`~trajbench.converters.synthetic.scene` (one scene), :mod:`~trajbench.converters.synthetic.records`
(table records), :mod:`~trajbench.converters.synthetic.stats` (``SYNTHETIC_STATS.json``) and
:mod:`~trajbench.converters.synthetic.writer` (the dataroot). This package re-exports their public
names.
"""

from __future__ import annotations

from trajbench.converters.synthetic.annotation import (
    ANCHOR_NOISE_M,
    ANCHOR_PROBABILITY,
    FIXED_BOX_PROBABILITY,
    annotate,
)
from trajbench.converters.synthetic.config import (
    DENSITIES,
    EXTRA_SIZES,
    REAL_TRAINVAL,
    REALISTIC_MOVING_SHARES,
    REALISTIC_PARKED_SHARES,
    REALISTIC_PEDESTRIAN_SHARES,
    STATIC_OBJECTS,
    VEHICLE_TYPES,
    SynthConfig,
    SynthSummary,
    density_config,
)
from trajbench.converters.synthetic.names import (
    ATTRIBUTES,
    CATEGORIES,
    FUTURE_STEPS,
    LOCATION_CYCLE,
    LOCATIONS,
    MARKER_FILE,
    MINI_PRIORITY,
    NUM_IN_TRAIN_VAL,
    PAST_STEPS,
    PREDICTION_FILE,
    SENSORS,
    STATS_FILE,
    TABLE_NAMES,
    VERSIONS,
    VISIBILITIES,
    prediction_split_scenes,
    scene_priority,
)
from trajbench.converters.synthetic.network import (
    CHAMFER,
    CROSSING_DEPTH,
    DENSE_STEP,
    MOUTH_MARGIN,
    SHOULDER,
    SIDEWALK,
    Intersection,
    Lane,
    Road,
    SynthMap,
)
from trajbench.converters.synthetic.paths import (
    STRAIGHT_RADIUS,
    Piece,
    Pose,
    arclines,
    dense_stations,
    offset_pieces,
    outline_stations,
    path_end,
    path_length,
    reverse_pieces,
    sample_path,
)
from trajbench.converters.synthetic.records import (
    prediction_entries_of,
)
from trajbench.converters.synthetic.road_map import (
    CITY_JITTER,
    CITY_MARGIN,
    CITY_SPACING,
    CITY_YAW,
    build_map,
)
from trajbench.converters.synthetic.scene import (
    simulate_scene,
)
from trajbench.converters.synthetic.stats import (
    category_group,
    dataroot_stats,
)
from trajbench.converters.synthetic.traffic import (
    CYCLIST_CURB_OFFSET,
    SIM_DT,
    SIM_LEAD,
    Agent,
    SceneResult,
)
from trajbench.converters.synthetic.writer import (
    SCENES_PER_LOG,
    write_dataroot,
    write_dataroot_summary,
)
from trajbench.core.splits import SCENE_SPLITS_FILE

__all__ = [
    "ANCHOR_NOISE_M",
    "ANCHOR_PROBABILITY",
    "FIXED_BOX_PROBABILITY",
    "annotate",
    "ATTRIBUTES",
    "Agent",
    "CATEGORIES",
    "CHAMFER",
    "CITY_JITTER",
    "CITY_MARGIN",
    "CITY_SPACING",
    "CITY_YAW",
    "CROSSING_DEPTH",
    "CYCLIST_CURB_OFFSET",
    "DENSE_STEP",
    "DENSITIES",
    "EXTRA_SIZES",
    "FUTURE_STEPS",
    "Intersection",
    "LOCATIONS",
    "LOCATION_CYCLE",
    "Lane",
    "MARKER_FILE",
    "MINI_PRIORITY",
    "MOUTH_MARGIN",
    "NUM_IN_TRAIN_VAL",
    "PAST_STEPS",
    "PREDICTION_FILE",
    "Piece",
    "Pose",
    "REALISTIC_MOVING_SHARES",
    "REALISTIC_PARKED_SHARES",
    "REALISTIC_PEDESTRIAN_SHARES",
    "REAL_TRAINVAL",
    "Road",
    "SCENES_PER_LOG",
    "SCENE_SPLITS_FILE",
    "SENSORS",
    "SHOULDER",
    "SIDEWALK",
    "SIM_DT",
    "SIM_LEAD",
    "STATIC_OBJECTS",
    "STATS_FILE",
    "STRAIGHT_RADIUS",
    "SceneResult",
    "SynthConfig",
    "SynthMap",
    "SynthSummary",
    "TABLE_NAMES",
    "VEHICLE_TYPES",
    "VERSIONS",
    "VISIBILITIES",
    "arclines",
    "build_map",
    "category_group",
    "dataroot_stats",
    "dense_stations",
    "density_config",
    "offset_pieces",
    "outline_stations",
    "path_end",
    "path_length",
    "prediction_entries_of",
    "prediction_split_scenes",
    "reverse_pieces",
    "sample_path",
    "scene_priority",
    "simulate_scene",
    "write_dataroot",
    "write_dataroot_summary",
]
