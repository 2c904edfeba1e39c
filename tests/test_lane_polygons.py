"""Lane and lane-connector polygons are built like real nuScenes ones, as trajdata reads them.

trajdata's nuScenes map cache splits a lane polygon's exterior nodes into a right and a
left edge: each node is put on the side of the lane's centreline (the devkit's
``discretize_lane`` at 0.5 m, exact repeats removed) where it lies, judged against the
centreline direction at its nearest centreline point (perp product < 0: right), and it
takes exactly one contiguous (cyclic) run of right-side nodes. The checks below apply that
rule with the devkit itself, and more: no node lies on the centreline line (|perp| small),
the right run goes along the lane and the left run comes back.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from nuscenes.map_expansion import arcline_path_utils
from nuscenes.map_expansion.map_api import NuScenesMap

from trajbench.converters.synthetic import SynthConfig, write_dataroot

RESOLUTION_M = 0.5  # trajdata's centreline step


def _centreline(nusc_map: NuScenesMap, token: str) -> np.ndarray:
    points = np.array(
        arcline_path_utils.discretize_lane(nusc_map.arcline_path_3[token], RESOLUTION_M)
    )[:, :2]
    step = np.linalg.norm(np.diff(points, axis=0, prepend=0), axis=1)
    return np.delete(points, np.flatnonzero(step < 1e-10), axis=0)


def _sides(nusc_map: NuScenesMap, record: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(polygon nodes (N, 2), perp products (N,), station of each node's nearest point)."""
    polygon = nusc_map.get("polygon", record["polygon_token"])
    nodes = np.array(
        [
            (nusc_map.get("node", t)["x"], nusc_map.get("node", t)["y"])
            for t in polygon["exterior_node_tokens"]
        ]
    )
    mid = _centreline(nusc_map, record["token"])
    nearest = np.argmin(np.linalg.norm(nodes[:, None] - mid[None], axis=-1), axis=1)
    direction = np.diff(mid, axis=0, prepend=mid[[0]] - (mid[[1]] - mid[[0]]))[nearest]
    offset = nodes - mid[nearest]
    perp = direction[:, 0] * offset[:, 1] - direction[:, 1] * offset[:, 0]
    return nodes, perp / np.linalg.norm(direction, axis=1), nearest


def _check_map(nusc_map: NuScenesMap) -> int:
    checked = 0
    for layer in ("lane", "lane_connector"):
        for record in getattr(nusc_map, layer):
            _, perp, nearest = _sides(nusc_map, record)
            right = perp < 0
            where = f"{layer} {record['token']}"
            # every node well off the centreline (lanes are >= 2.8 m wide)
            assert np.all(np.abs(perp) > 0.5), (where, perp)
            # exactly one contiguous run of right-side nodes (cyclically): one rise
            rises = np.flatnonzero(np.roll(right, 1) < right)
            assert len(rises) == 1, (where, right.astype(int).tolist())
            run = np.roll(np.arange(len(right)), -int(rises[0]))
            ordered = nearest[run]
            n_right = int(right.sum())
            assert 2 <= n_right <= len(right) - 2, where
            # along one boundary (right side, forwards) and back along the other
            assert np.all(np.diff(ordered[:n_right]) >= 0), (where, ordered.tolist())
            assert np.all(np.diff(ordered[n_right:]) <= 0), (where, ordered.tolist())
            checked += 1
    return checked


@pytest.mark.parametrize(
    "config",
    [
        SynthConfig(scenes=1, seed=3, location="boston-seaport"),
        SynthConfig(scenes=1, seed=4, location="singapore-onenorth"),
    ],
    ids=["boston", "onenorth"],
)
def test_every_lane_has_one_right_run_along_and_one_left_run_back(
    tmp_path: Path, config: SynthConfig
) -> None:
    root = write_dataroot(tmp_path / "dataroot", config)
    assert config.location is not None
    nusc_map = NuScenesMap(dataroot=str(root), map_name=config.location)
    assert _check_map(nusc_map) == len(nusc_map.lane) + len(nusc_map.lane_connector) > 100


def test_the_rule_catches_a_polygon_whose_nodes_sit_on_a_piece_end(tmp_path: Path) -> None:
    """A node nearest a repeated centreline point (two arcline records meeting) has no
    side: the check above must see it. Here one node of a real synthetic lane is moved
    onto its centreline, which the rule flags."""
    config = SynthConfig(scenes=1, seed=3, location="boston-seaport")
    root = write_dataroot(tmp_path / "dataroot", config)
    nusc_map = NuScenesMap(dataroot=str(root), map_name="boston-seaport")
    record = nusc_map.lane[0]
    polygon = nusc_map.get("polygon", record["polygon_token"])
    mid = _centreline(nusc_map, record["token"])
    node = nusc_map.get("node", polygon["exterior_node_tokens"][1])
    node["x"], node["y"] = float(mid[len(mid) // 2, 0]), float(mid[len(mid) // 2, 1])
    with pytest.raises(AssertionError):
        _check_map(nusc_map)
