"""Scenes -> prediction splits: the official nuScenes split, a seeded one, or a single split."""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from typing import Any

import numpy as np

from trajbench.core.errors import ConfigError, DataError
from trajbench.core.splits import nuscenes_scene_splits

SPLIT_MODES = ("auto", "official", "seeded", "single")
SPLIT_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


def assign_splits(
    scenes: Sequence[str],
    versions: Sequence[str],
    split_mode: str = "auto",
    val_fraction: float = 0.25,
    split_seed: int = 0,
    select_fraction: float = 0.0,
    single_split: str | None = None,
) -> tuple[dict[str, str], dict[str, Any]]:
    """``{scene: split}`` and a description of how the split was made.

    ``auto``: the official nuScenes prediction split if every scene is a nuScenes scene
    (mini names when every ``version`` mentions ``mini``), a seeded split if none is.
    ``official``: the nuScenes split or an error. ``seeded``: scenes sorted by name, permuted
    with ``numpy.random.default_rng(split_seed)``, the first ``round(val_fraction * n)``
    (at least 1, at most n - 1) go to ``val``; with ``select_fraction`` > 0 the next
    ``round(select_fraction * n)`` (at least 1) go to the selection split ``train_val``;
    the rest (at least 1) to ``train``. ``val`` does not depend on ``select_fraction``.
    ``single``: every scene goes to the one split named ``single_split`` (e.g. ``test``:
    a folder of one's own scenarios to evaluate a trained model on; one scene is enough).
    """
    if split_mode not in SPLIT_MODES:
        raise ConfigError(f"split mode must be one of {SPLIT_MODES}, got {split_mode!r}")
    names = sorted(set(scenes))
    if split_mode == "single":
        if single_split is None or not SPLIT_NAME.fullmatch(single_split) or single_split == "all":
            raise ConfigError(
                "split mode 'single' needs one split name (--split NAME, e.g. --split test): "
                f"letters, digits, '_', '-', '.', got {single_split!r}"
            )
        if not names:
            raise ConfigError("split mode 'single' found no scenes")
        return {scene: single_split for scene in names}, {
            "mode": f"every scene in one split {single_split!r}",
            "requested": split_mode,
            "split_name": single_split,
        }
    official = nuscenes_scene_splits()
    known = {scene for split, members in official.items() for scene in members}
    in_nuscenes = [s for s in names if s in known]
    use_official = split_mode == "official" or (split_mode == "auto" and in_nuscenes)
    if use_official:
        strangers = [s for s in names if s not in known]
        if strangers:
            raise DataError(
                f"{len(strangers)} of {len(names)} scenes are not nuScenes scenes (e.g. {strangers[:3]}), "
                "so the official nuScenes split cannot place them; use split mode 'seeded'"
            )
        mini = bool(versions) and all("mini" in v for v in versions)
        allowed = ("mini_train", "mini_val") if mini else ("train", "train_val", "val")
        result = {}
        for scene in names:
            split = next((s for s in allowed if scene in official[s]), None)
            if split is None:
                where = [s for s, members in official.items() if scene in members]
                raise DataError(
                    f"scene {scene} is in the nuScenes {where} list, not in the prediction splits "
                    f"{list(allowed)} of a {'v1.0-mini' if mini else 'v1.0-trainval'} conversion; "
                    "test scenes have no public annotations; use split mode 'seeded' to place them anyway"
                )
            result[scene] = split
        return result, {"mode": "official nuScenes prediction split", "requested": split_mode}
    if not 0.0 < val_fraction < 1.0:
        raise ConfigError(f"val fraction must be in (0, 1), got {val_fraction}")
    if not 0.0 <= select_fraction < 1.0 or not math.isfinite(select_fraction):
        raise ConfigError(f"select fraction must be in [0, 1), got {select_fraction}")
    wanted = 3 if select_fraction > 0 else 2
    if len(names) < wanted:
        kind = "train/train_val/val" if wanted == 3 else "train/val"
        raise ConfigError(
            f"a seeded {kind} split needs at least {wanted} scenes, found {len(names)}"
        )
    order = np.random.default_rng(split_seed).permutation(len(names))
    n_val = min(max(int(round(val_fraction * len(names))), 1), len(names) - 1)
    n_select = 0
    if select_fraction > 0:
        n_select = max(int(round(select_fraction * len(names))), 1)
        if n_val + n_select > len(names) - 1:
            raise ConfigError(
                f"val fraction {val_fraction} and select fraction {select_fraction} of "
                f"{len(names)} scenes leave no training scene"
            )
    val = {names[i] for i in order[:n_val]}
    select = {names[i] for i in order[n_val : n_val + n_select]}
    result = {
        scene: ("val" if scene in val else "train_val" if scene in select else "train")
        for scene in names
    }
    info: dict[str, Any] = {
        "mode": "seeded scene split",
        "requested": split_mode,
        "seed": split_seed,
        "val_fraction": val_fraction,
    }
    if n_select:
        info["select_fraction"] = select_fraction
        info["selection_split"] = "train_val"
    return result, info
