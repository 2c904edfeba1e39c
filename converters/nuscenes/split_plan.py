"""Which entries a prediction split holds, resolved to target annotations and checked.

Split
-----
``split`` entries are ``"<instance>_<sample>"`` strings from
``maps/prediction/prediction_scenes.json`` (``{scene_name: [entry, ...]}``), taken for
the scenes of the split, in the order of the official scene list
(``converters/nuscenes_scene_splits.json``): ``train_val`` is the first 200 scenes of
the official ``train`` list and the prediction ``train`` split the rest, as the devkit's
``get_prediction_challenge_split`` does. ``all`` means the version's own splits
(``mini_train``, ``mini_val`` for v1.0-mini; ``train``, ``train_val``, ``val`` otherwise).
A scene that the split file lists for one of those splits must be in the version's
scene table; for another split (e.g. ``mini_train`` from a v1.0-trainval dataroot, or
``val`` from v1.0-mini) scenes outside the version are left out and counted in the
manifest (``scenes_outside_version``). Every entry must name a known instance and
sample of that scene, with an annotation there, of an agent category.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from trajbench import schema
from trajbench.converters.nuscenes.tables import NuScenesTables
from trajbench.core.errors import ConfigError, DataError
from trajbench.core.io import printable, read_json
from trajbench.core.splits import nuscenes_scene_splits

VERSIONS = ("v1.0-trainval", "v1.0-mini")
PREDICTION_FILE = Path("maps") / "prediction" / "prediction_scenes.json"
MINI_SPLITS = ("mini_train", "mini_val")
TRAINVAL_SPLITS = ("train", "train_val", "val")


def home_splits(version: str) -> tuple[str, ...]:
    """The prediction splits whose scenes all belong to ``version`` (what ``all`` means)."""
    return MINI_SPLITS if version == "v1.0-mini" else TRAINVAL_SPLITS


def resolve_splits(names: Iterable[str], version: str) -> tuple[str, ...]:
    """Expand ``all`` and check split names; raises ConfigError for an unknown name."""
    out: list[str] = []
    for name in names:
        chosen = home_splits(version) if name == "all" else (name,)
        for split in chosen:
            if split not in schema.PREDICTION_SPLITS:
                raise ConfigError(
                    f"unknown split {split!r}; use one of {list(schema.PREDICTION_SPLITS)} or 'all'"
                )
            if split not in out:
                out.append(split)
    if not out:
        raise ConfigError("no split given")
    return tuple(out)


def official_split_scenes(split: str) -> list[str]:
    """Scene names of a prediction split, in the official order (no devkit needed).

    From :func:`trajbench.core.splits.nuscenes_scene_splits` (official ``train`` cut into
    ``train_val`` and ``train``).
    """
    scenes = nuscenes_scene_splits()
    if split not in scenes:
        raise ConfigError(f"unknown split {split!r}; use one of {list(schema.PREDICTION_SPLITS)}")
    return scenes[split]


@dataclass
class SplitPlan:
    """Entries of one split grouped by scene: sample ids and target annotation indices."""

    split: str
    entries: dict[str, tuple[list[str], np.ndarray]]  # scene name -> (sample ids, ann indices)
    scenes_outside_version: int = 0

    @property
    def count(self) -> int:
        return sum(len(ids) for ids, _ in self.entries.values())


def read_prediction_file(dataroot: Path) -> dict[str, list[str]]:
    path = Path(dataroot) / PREDICTION_FILE
    data = read_json(path, "prediction split file")  # a duplicate scene key is refused
    if not isinstance(data, dict):
        raise DataError(f"{path}: expected an object {{scene_name: [entries]}}")
    for scene_name, entries in data.items():
        if not isinstance(entries, list) or not all(isinstance(e, str) for e in entries):
            raise DataError(
                f"{path}: scene {printable(repr(scene_name))}: expected a list of "
                "'<instance>_<sample>' strings"
            )
    return data


class AnnotationLookup:
    """(sample index, instance index) -> annotation index, through sorted int64 keys."""

    def __init__(self, tables: NuScenesTables):
        self.instances = max(len(tables.instance_token), 1)
        keys = tables.ann_sample * self.instances + tables.ann_instance
        self.order = np.argsort(keys, kind="stable")
        self.keys = keys[self.order]
        repeated = np.flatnonzero(self.keys[1:] == self.keys[:-1])
        if len(repeated):
            a = int(self.order[repeated[0] + 1])
            raise DataError(
                f"{tables.table('sample_annotation')}: record {a} (token {tables.ann_token[a]!r}): "
                f"instance {tables.instance_token[int(tables.ann_instance[a])]!r} is annotated twice in "
                f"sample {tables.sample_token[int(tables.ann_sample[a])]!r}"
            )

    def find(self, samples: np.ndarray, instances: np.ndarray) -> np.ndarray:
        """Annotation index per (sample, instance) pair; -1 where there is none."""
        wanted = np.asarray(samples, np.int64) * self.instances + np.asarray(instances, np.int64)
        at = np.minimum(np.searchsorted(self.keys, wanted), max(len(self.keys) - 1, 0))
        if len(self.keys) == 0:
            return np.full(len(wanted), -1, dtype=np.int64)
        return np.where(self.keys[at] == wanted, self.order[at], -1)


def plan_split(
    split: str,
    version: str,
    tables: NuScenesTables,
    lookup: AnnotationLookup,
    prediction: Mapping[str, list[str]],
    prediction_path: Path,
) -> SplitPlan:
    """Resolve a split's entries to target annotations, checking every token."""
    plan = SplitPlan(split, {})
    home = split in home_splits(version)
    for scene_name in official_split_scenes(split):
        entries = prediction.get(scene_name, [])
        if not entries:
            continue
        scene = tables.scene_index.get(scene_name)
        if scene is None:
            if home:
                raise DataError(
                    f"{prediction_path}: scene {scene_name!r} of split {split!r} is not in "
                    f"{tables.table('scene')}"
                )
            plan.scenes_outside_version += 1
            continue
        if len(set(entries)) != len(entries):
            seen: set[str] = set()
            repeated = next(e for e in entries if e in seen or seen.add(e))  # type: ignore[func-returns-value]
            raise DataError(
                f"{prediction_path}: scene {scene_name!r}: entry {repeated!r} is listed more than "
                "once (each sample may appear once)"
            )
        samples = np.empty(len(entries), dtype=np.int64)
        instances = np.empty(len(entries), dtype=np.int64)
        for j, entry in enumerate(entries):
            parts = entry.split("_")
            if len(parts) != 2:
                raise DataError(
                    f"{prediction_path}: scene {scene_name!r}: entry {entry!r} is not '<instance>_<sample>'"
                )
            instance = tables.instance_index.get(parts[0])
            if instance is None:
                raise DataError(
                    f"{prediction_path}: entry {entry!r} names instance {parts[0]!r}, "
                    f"which is not in {tables.table('instance')}"
                )
            sample = tables.sample_index.get(parts[1])
            if sample is None:
                raise DataError(
                    f"{prediction_path}: entry {entry!r} names sample {parts[1]!r}, "
                    f"which is not in {tables.table('sample')}"
                )
            if int(tables.sample_scene[sample]) != tables.scene_index[scene_name]:
                actual = tables.scene_name[int(tables.sample_scene[sample])]
                raise DataError(
                    f"{prediction_path}: entry {entry!r} is listed under {scene_name!r} "
                    f"but its sample belongs to {actual!r}"
                )
            if tables.instance_type[instance] < 0:
                raise DataError(
                    f"{prediction_path}: entry {entry!r}: instance {parts[0]!r} is a "
                    f"{tables.instance_category[instance]!r}, not an agent"
                )
            samples[j], instances[j] = sample, instance
        anns = lookup.find(samples, instances)
        missing = np.flatnonzero(anns < 0)
        if len(missing):
            entry = entries[int(missing[0])]
            raise DataError(
                f"{prediction_path}: entry {entry!r}: the instance has no annotation in that "
                f"sample ({tables.table('sample_annotation')})"
            )
        plan.entries[scene_name] = (list(entries), anns)
    return plan
