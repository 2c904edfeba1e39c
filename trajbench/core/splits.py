"""The official nuScenes scene splits, read from one file in one place.

``converters/nuscenes_scene_splits.json`` holds the devkit's scene lists
(``nuscenes.utils.splits``, nuscenes-devkit 1.2.0): ``train`` (700), ``val`` (150), ``test``
(150), ``mini_train`` (8), ``mini_val`` (2), and ``num_in_train_val`` (200). The
prediction challenge cuts official ``train`` in two: its first ``num_in_train_val``
scenes are the prediction split ``train_val`` (model selection), the rest ``train``.
A ground module: it imports nothing from trajbench. (The file lives in ``converters/``;
``trajbench.converters.synthetic`` reads it through this module.)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

SCENE_SPLITS_FILE = (
    Path(__file__).resolve().parents[2] / "converters" / "nuscenes_scene_splits.json"
)


@dataclass(frozen=True)
class SceneSplits:
    """The file's content: the devkit's scene lists, uncut, and the train_val cut."""

    official: dict[str, list[str]]  # train, val, test, mini_train, mini_val (official order)
    num_in_train_val: int  # prediction train_val = official train[:num_in_train_val]

    def prediction(self) -> dict[str, list[str]]:
        """Scene names per split with ``train`` cut for prediction.

        ``mini_train``, ``mini_val``, ``train_val`` = official train[:cut], ``train`` =
        official train[cut:], ``val`` and ``test``, where cut = ``num_in_train_val``.
        """
        train = list(self.official["train"])
        cut = self.num_in_train_val
        return {
            "mini_train": list(self.official["mini_train"]),
            "mini_val": list(self.official["mini_val"]),
            "train_val": train[:cut],
            "train": train[cut:],
            "val": list(self.official["val"]),
            "test": list(self.official["test"]),
        }


def read_scene_splits(path: Path = SCENE_SPLITS_FILE) -> SceneSplits:
    """Parse the scene-splits file (the one parser of it)."""
    data = json.loads(Path(path).read_text())
    scenes = data["scenes"]
    return SceneSplits(
        official={str(name): [str(s) for s in members] for name, members in scenes.items()},
        num_in_train_val=int(data["num_in_train_val"]),
    )


def nuscenes_scene_splits(path: Path = SCENE_SPLITS_FILE) -> dict[str, list[str]]:
    """The prediction splits' scene names (:meth:`SceneSplits.prediction`)."""
    return read_scene_splits(path).prediction()
