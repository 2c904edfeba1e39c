"""The converter core: lane segmentation, lane labels, sample assembly, shard writing."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pytest

from trajbench import schema
from trajbench.converters.common import (
    ConvertConfig,
    LaneInput,
    LaneMap,
    NeighborBatch,
    NeighborTrack,
    ShardJob,
    build_sample,
    plan_shards,
    run_conversion,
)
from trajbench.converters.geometry import nearest_segment_labels, resample_polyline, split_polyline
from trajbench.core.errors import ConfigError, DataError
from trajbench.data import ShardDataset


def test_resample_polyline_spacing_and_endpoints() -> None:
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.5]])
    out = resample_polyline(line, 1.0)
    assert len(out) == int(np.ceil(15.5)) + 1
    np.testing.assert_allclose(out[0], [0, 0])
    np.testing.assert_allclose(out[-1], [10, 5.5])
    assert np.linalg.norm(np.diff(out, axis=0), axis=1).max() <= 1.0 + 1e-9


def test_split_polyline_segments_share_joints() -> None:
    pts = np.stack([np.arange(25.0), np.zeros(25)], axis=1)
    segments = split_polyline(pts, 10)
    assert [len(s) for s in segments] == [10, 10, 7]
    np.testing.assert_allclose(segments[0][-1], segments[1][0])
    np.testing.assert_allclose(np.concatenate([segments[0], segments[1][1:], segments[2][1:]]), pts)


def test_nearest_segment_labels_uses_distance_to_the_polyline() -> None:
    lanes = np.zeros((2, 3, 2))
    lanes[0] = [[0, 0], [0, 5], [0, 10]]  # along +y at x = 0
    lanes[1] = [[4, 0], [4, 5], [4, 10]]  # along +y at x = 4
    mask = np.ones((2, 3), bool)
    future = np.array([[1.0, 2.5], [3.5, 7.0], [9.0, 9.0]])
    labels = nearest_segment_labels(future, np.array([True, True, False]), lanes, mask)
    assert labels.tolist() == [0, 1, -1]


def _straight_map() -> LaneMap:
    main = LaneInput("lane-a", np.stack([np.zeros(61), np.arange(-20.0, 41.0)], axis=1))
    follow = LaneInput(
        "lane-b", np.stack([np.zeros(41), np.arange(40.0, 81.0)], axis=1), predecessors=("lane-a",)
    )
    far = LaneInput("lane-far", np.stack([np.full(11, 500.0), np.arange(11.0)], axis=1))
    return LaneMap.build([main, follow, far], segment_points=10)


def test_lane_map_chains_predecessors_across_lanes() -> None:
    lane_map = _straight_map()
    first_b = lane_map.token.index("lane-b")
    last_a = max(i for i, t in enumerate(lane_map.token) if t == "lane-a")
    assert lane_map.predecessor[first_b] == last_a
    assert lane_map.predecessor[lane_map.token.index("lane-a")] == -1


def _sample(config: ConvertConfig, yaw: float = np.pi / 2) -> dict:
    history = np.stack([np.zeros(5), np.arange(-4.0, 1.0) * 5.0], axis=1) + [100.0, 0.0]
    future = np.stack([np.zeros(12), np.arange(1.0, 13.0) * 5.0], axis=1) + [100.0, 0.0]
    lane = LaneInput("lane", np.stack([np.full(121, 100.0), np.arange(-20.0, 101.0)], axis=1))
    neighbor = NeighborTrack("other", 0, history + [3.0, 0.0], np.ones(5, bool))
    far = NeighborTrack("far", 0, history + [300.0, 0.0], np.ones(5, bool))
    return build_sample(
        sample_id="i_s",
        split="train",
        source="test",
        scene_name="scene-0001",
        location="loc",
        instance_token="i",
        sample_token="s",
        timestamp=0,
        target_type=0,
        target_yaw=yaw,
        target_history=history,
        target_history_mask=np.ones(5, bool),
        target_future=future,
        target_future_mask=np.ones(12, bool),
        neighbors=[neighbor, far],
        lane_map=LaneMap.build([lane], config.lane_segment_points),
        config=config,
        where="test",
    )


def test_build_sample_agent_frame_and_inverse() -> None:
    config = ConvertConfig()
    row = _sample(config, yaw=0.3)  # heading differs from the motion: the frame follows yaw
    assert row["neighbor_count"] == 1 and row["neighbor_id"] == ["other"]
    np.testing.assert_allclose(row["target_history"][-1], [0, 0], atol=1e-6)
    back = schema.to_global(
        row["target_future"], (row["origin_x"], row["origin_y"]), row["rotation"]
    )
    expected = np.stack([np.zeros(12), np.arange(1.0, 13.0) * 5.0], axis=1) + [100.0, 0.0]
    np.testing.assert_allclose(back, expected, atol=1e-4)
    schema.validate_row(row, config.lane_segment_points, "test")


def test_build_sample_heading_points_along_plus_y() -> None:
    row = _sample(ConvertConfig(), yaw=np.pi / 2)  # moving north, heading north
    np.testing.assert_allclose(row["target_future"][:, 0], 0.0, atol=1e-5)
    assert np.all(row["target_future"][:, 1] > 0)
    assert np.all(row["lane_label"] >= 0)
    # every label points to the segment that really is closest
    seg = row["lane_points"]
    for t, label in enumerate(row["lane_label"]):
        d = np.linalg.norm(seg - row["target_future"][t], axis=-1)
        d = np.where(row["lane_point_mask"], d, np.inf).min(axis=1)
        assert d[label] <= d.min() + 0.5  # point-to-polyline vs point-to-vertex slack


def test_translate_frame_only_shifts() -> None:
    row = _sample(ConvertConfig(frame="translate"), yaw=0.3)
    assert row["rotation"] == 0.0
    np.testing.assert_allclose(row["target_future"][:, 1], np.arange(1.0, 13.0) * 5.0, atol=1e-5)


def test_bad_config_is_rejected() -> None:
    with pytest.raises(ConfigError, match="frame"):
        ConvertConfig(frame="sideways")


def test_build_sample_rejects_non_finite() -> None:
    config = ConvertConfig()
    with pytest.raises(DataError, match="non-finite"):
        build_sample(
            sample_id="x",
            split="train",
            source="t",
            scene_name="s",
            location="l",
            instance_token="i",
            sample_token="s",
            timestamp=0,
            target_type=0,
            target_yaw=0.0,
            target_history=np.array([[0, 0], [0, 0], [0, 0], [0, 0], [np.nan, 0]]),
            target_history_mask=np.ones(5, bool),
            target_future=np.zeros((12, 2)),
            target_future_mask=np.ones(12, bool),
            neighbors=[],
            lane_map=_straight_map(),
            config=config,
            where="file.json",
        )


def test_run_conversion_writes_resumable_shards(tmp_path) -> None:
    config = ConvertConfig(scenes_per_shard=2)
    jobs = plan_shards({"train": ["s1", "s2", "s3"], "val": ["s4"]}, config.scenes_per_shard)
    calls: list[ShardJob] = []

    def extract(job: ShardJob) -> list[dict]:
        calls.append(job)
        return [
            dict(_sample(config), sample_id=f"{scene}_x", split=job.split) for scene in job.scenes
        ]

    manifest = run_conversion(
        out=tmp_path,
        source="test",
        source_label="unit",
        jobs=jobs,
        extract=extract,
        config=config,
        fingerprint="abc",
        progress=False,
    )
    assert manifest["splits"] == {
        "train": {"samples": 3, "shards": 2},
        "val": {"samples": 1, "shards": 1},
    }
    assert (
        json.loads((tmp_path / "manifest.json").read_text())["schema_version"]
        == schema.SCHEMA_VERSION
    )
    assert len(calls) == 3
    calls.clear()
    run_conversion(
        out=tmp_path,
        source="test",
        source_label="unit",
        jobs=jobs,
        extract=extract,
        config=config,
        fingerprint="abc",
        progress=False,
    )
    assert calls == []  # everything was finished: nothing redone
    dataset = ShardDataset(tmp_path, "train")
    assert len(dataset) == 3
    batch = dataset.collate(dataset.samples)
    assert batch.agent_history.shape == (3, 2, 5, 2)
    assert not list(tmp_path.rglob("*.tmp"))
    with pytest.raises(ConfigError, match="other settings"):
        run_conversion(
            out=tmp_path,
            source="test",
            source_label="unit",
            jobs=jobs,
            extract=extract,
            config=config,
            fingerprint="changed",
            progress=False,
        )


def test_run_conversion_failure_leaves_no_partial_shard(tmp_path) -> None:
    config = ConvertConfig()
    jobs = plan_shards({"train": ["s1"]}, 4)

    def extract(job: ShardJob) -> list[dict]:
        row = _sample(config)
        row["lane_points"] = row["lane_points"][:1]  # wrong size: rejected by the writer
        return [row]

    with pytest.raises(DataError, match="lane_points"):
        run_conversion(
            out=tmp_path,
            source="test",
            source_label="unit",
            jobs=jobs,
            extract=extract,
            config=config,
            fingerprint="abc",
            progress=False,
        )
    assert not list(tmp_path.rglob("*.parquet")) and not list(tmp_path.rglob("*.tmp"))


def _dense_case(seed: int) -> tuple[dict, list[NeighborTrack]]:
    """A target among many neighbours (some equidistant, filtered or masked) on a lane grid."""
    rng = np.random.default_rng(seed)
    history = np.stack([np.zeros(5), np.arange(-4.0, 1.0) * 2.0], axis=1) + [200.0, 100.0]
    future = np.stack([rng.normal(0, 3, 12), np.arange(1.0, 13.0) * 4.0], axis=1) + [200.0, 100.0]
    lanes = [
        LaneInput(f"lane-{i}", np.stack([np.full(90, 180.0 + 4.0 * i), np.arange(60.0, 150.0)], 1))
        for i in range(10)
    ]
    tracks = []
    for i in range(80):
        offset = rng.normal(0, 30, 2) if i % 4 else np.array([3.0, 4.0]) * (1 - 2 * (i % 8 == 0))
        mask = rng.random(5) > 0.2
        mask[-1] = i % 9 != 0  # some without a current position
        tracks.append(NeighborTrack(f"agent-{i}", int(i % 5), history + offset, mask))
    kwargs = dict(
        sample_id="i_s",
        split="train",
        source="test",
        scene_name="scene-0001",
        location="loc",
        instance_token="i",
        sample_token="s",
        timestamp=0,
        target_type=0,
        target_yaw=float(rng.uniform(-np.pi, np.pi)),
        target_history=history,
        target_history_mask=np.ones(5, bool),
        target_future=future,
        target_future_mask=rng.random(12) > 0.1,
        lane_map=LaneMap.build(lanes, 10),
        config=ConvertConfig(max_neighbors=16, neighbor_types=("vehicle", "cyclist")),
        where="test",
    )
    return kwargs, tracks


def _rows_equal(a: dict, b: dict) -> bool:
    for key in a:
        x, y = a[key], b[key]
        if isinstance(x, np.ndarray):
            if x.dtype != y.dtype or x.shape != y.shape or x.tobytes() != y.tobytes():
                return False
        elif type(x) is not type(y) or x != y:
            return False
    return a.keys() == b.keys()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_neighbour_batch_gives_the_row_of_the_track_list(seed: int) -> None:
    kwargs, tracks = _dense_case(seed)
    from_list = build_sample(neighbors=tracks, **kwargs)
    from_batch = build_sample(neighbors=NeighborBatch.from_tracks(tracks), **kwargs)
    assert _rows_equal(from_list, from_batch)
    # the rule itself: candidates of the listed types with a current position, nearest
    # first (input order on ties: the 3-4-5 offsets are exactly 5 m away), at most 16
    origin = kwargs["target_history"][-1]
    allowed = {schema.AGENT_TYPES["vehicle"], schema.AGENT_TYPES["cyclist"]}
    expected = sorted(
        (float(np.hypot(*(t.history[-1] - origin))), i)
        for i, t in enumerate(tracks)
        if t.agent_type in allowed
        and t.history_mask[-1]
        and np.hypot(*(t.history[-1] - origin)) <= 50.0
    )[:16]
    assert from_batch["neighbor_id"] == [tracks[i].instance_token for _, i in expected]
    assert from_batch["neighbor_count"] == len(expected) > 4


def test_neighbour_batch_names_the_agent_with_a_non_finite_point() -> None:
    kwargs, tracks = _dense_case(0)
    bad = next(i for i, t in enumerate(tracks) if t.agent_type == 0 and t.history_mask.all())
    tracks[bad].history[2, 0] = np.inf
    ignored = next(i for i, t in enumerate(tracks) if t.agent_type == 1)
    tracks[ignored].history[:] = np.nan  # a pedestrian: not a candidate, not checked
    with pytest.raises(DataError, match=f"agent agent-{bad}$"):
        build_sample(neighbors=NeighborBatch.from_tracks(tracks), **kwargs)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_pruned_lane_labels_equal_scoring_every_segment(seed: int) -> None:
    kwargs, tracks = _dense_case(seed)
    row = build_sample(neighbors=tracks, **kwargs)
    segments = row["lane_points"].astype(np.float64)
    # the float32 row is close to, not equal to, the float64 frame the labels came from;
    # recompute the float64 frame the way build_sample does and score every segment
    lane_map = kwargs["lane_map"]
    order = [lane_map.token.index(t) for t in row["lane_token"]]
    assert len(set(row["lane_token"])) == 10 and len(order) == row["lane_count"] > 10
    candidates = lane_map.query_box(
        kwargs["target_history"][-1], kwargs["target_yaw"], kwargs["config"]
    )
    local = schema.to_local(
        lane_map.points[candidates], kwargs["target_history"][-1], row["rotation"]
    )
    seg_mask = lane_map.point_mask[candidates]
    dist = np.where(seg_mask, np.linalg.norm(local, axis=-1), np.inf).min(axis=1)
    sorted_ = np.lexsort((candidates, dist))
    local = np.where(seg_mask[sorted_][..., None], local[sorted_], 0.0)
    np.testing.assert_array_equal(local.astype(np.float32), row["lane_points"])
    future = schema.to_local(kwargs["target_future"], kwargs["target_history"][-1], row["rotation"])
    future = np.where(kwargs["target_future_mask"][:, None], future, 0.0)
    every = nearest_segment_labels(future, kwargs["target_future_mask"], local, seg_mask[sorted_])
    np.testing.assert_array_equal(row["lane_label"], every)
    assert (every >= 0).sum() == kwargs["target_future_mask"].sum() and segments.shape[0] > 10


# --------------------------------------------------------------------------- shard rows


def _dense_rows() -> list[dict]:
    """Rows of varied neighbour and lane counts, one without neighbours or lanes."""
    rows = []
    for seed in range(4):
        kwargs, tracks = _dense_case(seed)
        some = tracks[: 6 + 20 * seed]  # fewer candidates, fewer neighbours kept
        rows.append(dict(build_sample(neighbors=some, **kwargs), sample_id=f"r{seed}"))
    kwargs, _ = _dense_case(4)
    kwargs["lane_map"] = LaneMap.build([], 10)
    rows.append(dict(build_sample(neighbors=[], **kwargs), sample_id="empty"))
    assert rows[-1]["neighbor_count"] == 0 and rows[-1]["lane_count"] == 0
    assert len({r["lane_count"] for r in rows}) > 2 and len({r["neighbor_count"] for r in rows}) > 2
    return rows


def _table_value_by_value(rows: list[dict]) -> pa.Table:
    """The schema table built row by row with pyarrow (the reference of rows_to_table)."""
    from trajbench.schema.columns import _LIST_DTYPES

    columns = {}
    for name in schema.COLUMNS:
        field = schema.ARROW_SCHEMA.field(name)
        values = [row[name] for row in rows]
        if name in _LIST_DTYPES:
            values = [np.asarray(v, dtype=_LIST_DTYPES[name]).reshape(-1).tolist() for v in values]
        elif name in ("neighbor_id", "lane_token"):
            values = [list(v) for v in values]
        columns[name] = pa.array(values, type=field.type)
    return pa.table(columns, schema=schema.ARROW_SCHEMA)


def test_rows_to_table_equals_the_value_by_value_table() -> None:
    rows = _dense_rows()
    rows[1] = dict(
        rows[1], instance_token="ä-ünïcode", neighbor_id=["ø", *rows[1]["neighbor_id"][1:]]
    )
    expected = _table_value_by_value(rows)
    table = schema.rows_to_table(rows)
    assert table.equals(expected) and table.schema.equals(expected.schema)
    # the general path (lists, tuples, other dtypes, numpy scalars) gives the same table
    general = [
        {
            **row,
            "lane_points": row["lane_points"].astype(np.float64).tolist(),
            "target_history_mask": row["target_history_mask"].astype(np.int64),
            "lane_token": tuple(row["lane_token"]),
            "origin_x": np.float64(row["origin_x"]),
            "neighbor_count": np.int32(row["neighbor_count"]),
        }
        for row in rows
    ]
    assert schema.rows_to_table(general).equals(expected)
    assert schema.rows_to_table([]).equals(_table_value_by_value([]))


def _broken(rows: list[dict], index: int, **changes: object) -> list[dict]:
    rows = [dict(row) for row in rows]
    rows[index].update(changes)
    return rows


def _bad_cases(rows: list[dict]) -> list[list[dict]]:
    """Row lists with one or two bad rows, each kind of fault validate_row names."""
    history = rows[2]["neighbor_history"].copy()
    history[0, 1, 0] = np.nan
    lanes = rows[3]["lane_points"].copy()
    lanes[-1, -1, -1] = np.inf
    missing = [dict(row) for row in rows]
    del missing[2]["lane_label"]
    return [
        _broken(rows, 1, neighbor_history=history[:, :3]),  # wrong size
        _broken(rows, 2, neighbor_history=history),  # NaN coordinate
        _broken(rows, 3, lane_points=lanes),  # infinite lane point
        _broken(rows, 0, origin_yaw=float("inf")),  # non-finite scalar
        _broken(rows, 2, neighbor_count=rows[2]["neighbor_count"] + 1),  # count and lists disagree
        _broken(rows, 1, lane_token=rows[1]["lane_token"][:-1]),  # one token short
        _broken(rows, 4, target_future=np.zeros((11, 2), np.float32)),
        missing,
        _broken(_broken(rows, 3, rotation=float("nan")), 1, lane_label=np.zeros(3, np.int32)),
    ]


def _row_by_row_error(rows: list[dict]) -> str:
    with pytest.raises(DataError) as caught:
        for row in rows:
            schema.validate_row(row, 10, "shard.parquet")
    return str(caught.value)


def test_validate_rows_names_the_first_bad_row_as_validate_row_does(tmp_path) -> None:
    from trajbench.schema.validation import validate_rows

    rows = _dense_rows()
    validate_rows(rows, 10, "shard.parquet")  # good rows pass
    for i, case in enumerate(_bad_cases(rows)):
        message = _row_by_row_error(case)
        with pytest.raises(DataError) as caught:
            validate_rows(case, 10, "shard.parquet")
        assert str(caught.value) == message
        with pytest.raises(DataError) as written:
            schema.write_shard(case, tmp_path / f"shard-{i}.parquet", 10, where="shard.parquet")
        assert str(written.value) == message
        assert not list(tmp_path.iterdir())  # nothing written
    # the second bad row of the last case is the one named (row order kept)
    assert "sample r1: field lane_label has 3 values" in _row_by_row_error(_bad_cases(rows)[-1])


@pytest.mark.filterwarnings("ignore:overflow encountered in cast")
def test_validate_rows_checks_the_rows_own_values_not_their_float32_cast() -> None:
    from trajbench.schema.validation import validate_rows

    rows = _dense_rows()
    lanes = rows[0]["lane_points"].astype(np.float64)
    lanes[0, 0, 0] = 1e39  # finite, but infinite once cast to float32
    case = _broken(rows, 0, lane_points=lanes)
    for row in case:
        schema.validate_row(row, 10, "x")  # the row check accepts it ...
    validate_rows(case, 10, "x")  # ... and so does the column check
    assert np.isinf(schema.rows_to_table(case).column("lane_points")[0].values[0].as_py())
