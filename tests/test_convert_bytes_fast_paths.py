"""The conversion's fast paths write what the plain paths write, and refuse what they refuse.

- Optional columns (sizes, categories, headings) are checked and built from one flat
  buffer per column; the table equals the column built value by value from Python
  lists, and a bad row gets the error the one-row check gives.
- Map expansion records are checked a field at a time and polygon rings are rows of the
  node array; a hand-made map gives the drivable area computed by hand (and the same
  WKB as the union of polygons built from coordinate tuples), and each kind of bad
  record is named as the record-by-record loop names it.
- The cyclic collector is paused and the heap frozen only for the blocks that ask, and
  a conversion leaves both as it found them.
"""

from __future__ import annotations

import gc
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
import shapely
from shard_fixtures import make_sample

from trajbench import schema
from trajbench.converters.common.collector import collector_paused, frozen_heap
from trajbench.converters.nuscenes import convert_nuscenes
from trajbench.converters.nuscenes_map import build_drivable_area
from trajbench.core.errors import DataError
from trajbench.schema.tables import checked_table
from trajbench.schema.validation import validate_row

POINTS = 10  # lane segment points of make_sample's rows


def _without_neighbours(row: dict[str, Any]) -> dict[str, Any]:
    h = schema.HISTORY_STEPS
    return {
        **row,
        "neighbor_count": 0,
        "neighbor_id": [],
        "neighbor_type": np.zeros(0, np.int8),
        "neighbor_history": np.zeros((0, h, 2), np.float32),
        "neighbor_history_mask": np.zeros((0, h), bool),
    }


def _rows_with_optional() -> list[dict[str, Any]]:
    """Five rows (the third without neighbours) with sizes in several plain forms."""
    rng = np.random.default_rng(7)
    rows = []
    for index in range(5):
        row = make_sample("val", index, 0, POINTS)
        if index == 2:
            row = _without_neighbours(row)
        n = row["neighbor_count"]
        row["target_size"] = [4.5 + index, 1.875]  # a list of Python floats
        row["neighbor_size"] = rng.uniform(0.3, 12.0, (n, 2))  # float64, written as float
        row["target_category"] = index % 4
        row["neighbor_category"] = np.arange(n, dtype=np.int64)
        steps = schema.HISTORY_STEPS + schema.FUTURE_STEPS
        row["target_heading"] = np.linspace(-np.pi, np.pi, steps).astype(np.float32)
        rows.append(row)
    return rows


def _by_value(rows: list[dict[str, Any]], name: str, dtype: Any, type_: pa.DataType) -> pa.Array:
    """The column as pyarrow builds it from Python lists, one row at a time."""
    return pa.array(
        [np.asarray(row[name], dtype=dtype).reshape(-1).tolist() for row in rows], type=type_
    )


@pytest.mark.parametrize(
    ("float_type", "float_dtype", "float_arrow"),
    [("float32", np.float32, pa.float32()), ("float64", np.float64, pa.float64())],
)
def test_optional_columns_equal_the_value_by_value_arrays(
    float_type: str, float_dtype: Any, float_arrow: pa.DataType
) -> None:
    rows = _rows_with_optional()
    table = checked_table(rows, POINTS, "fixture", float_type=float_type)
    for name in ("target_size", "neighbor_size", "target_heading"):
        expected = _by_value(rows, name, float_dtype, pa.list_(float_arrow))
        assert table.column(name).combine_chunks().equals(expected), name
    assert (
        table.column("neighbor_category")
        .combine_chunks()
        .equals(_by_value(rows, "neighbor_category", np.int8, pa.list_(pa.int8())))
    )
    assert table.column("target_category").to_pylist() == [0, 1, 2, 3, 0]
    assert table.column("target_category").type == pa.int8()
    # hand-checked values: the third row has no neighbours, the first row's target size
    assert table.column("neighbor_size").to_pylist()[2] == []
    assert table.column("target_size").to_pylist()[0] == [4.5, 1.875]


def test_rows_of_mixed_forms_take_the_value_by_value_path_to_the_same_table() -> None:
    rows = _rows_with_optional()
    rows[2]["neighbor_size"] = []  # no neighbours as a flat empty list: no common shape
    rows[1]["target_category"] = np.int64(1)
    table = checked_table(rows, POINTS, "fixture")
    expected = _by_value(rows, "neighbor_size", np.float32, pa.list_(pa.float32()))
    assert table.column("neighbor_size").combine_chunks().equals(expected)
    assert table.column("target_category").to_pylist() == [0, 1, 2, 3, 0]


@pytest.mark.parametrize(
    ("column", "value", "message"),
    [
        ("neighbor_size", [1.0, 2.0, 3.0], "field neighbor_size has 3 values, expected 4"),
        ("neighbor_size", np.ones((3, 2)), "field neighbor_size has 6 values, expected 4"),
        ("target_size", [4.5, float("nan")], "non-finite coordinate in target_size"),
        ("neighbor_size", [[1.0, 2.0], [float("inf"), 1.0]], "non-finite coordinate in neighbor_size"),
        ("target_category", [1, 2], "field target_category has 2 values, expected 1"),
    ],
)  # fmt: skip
def test_a_bad_optional_value_gets_the_one_row_error(column: str, value: Any, message: str) -> None:
    rows = _rows_with_optional()
    rows[3][column] = value
    with pytest.raises(DataError) as whole:
        checked_table(rows, POINTS, "fixture.parquet")
    with pytest.raises(DataError) as single:
        validate_row(rows[3], POINTS, "fixture.parquet")
    assert str(whole.value) == str(single.value)
    assert str(whole.value) == f"fixture.parquet: sample {rows[3]['sample_id']}: {message}"


def test_an_optional_column_missing_from_one_row_is_refused() -> None:
    rows = _rows_with_optional()
    del rows[4]["neighbor_size"]
    with pytest.raises(DataError, match=r"optional columns .* the shard's first row has"):
        checked_table(rows, POINTS, "fixture.parquet")


# ---------------------------------------------------------------- map expansion records


def _map() -> dict[str, Any]:
    """A 10 m square with a 2 m square hole and a separate 4 m square (one int corner)."""
    corners = {
        "a0": (0.0, 0.0), "a1": (10, 0.0), "a2": (10.0, 10.0), "a3": (0.0, 10.0),
        "h0": (2.0, 2.0), "h1": (4.0, 2.0), "h2": (4.0, 4.0), "h3": (2.0, 4.0),
        "b0": (20.0, 0.0), "b1": (24.0, 0.0), "b2": (24.0, 4.0), "b3": (20.0, 4.0),
        "unused": (99.0, 99.0),
    }  # fmt: skip
    return {
        "node": [{"token": t, "x": x, "y": y} for t, (x, y) in corners.items()],
        "polygon": [
            {
                "token": "pA",
                "exterior_node_tokens": ["a0", "a1", "a2", "a3"],
                "holes": [{"node_tokens": ["h0", "h1", "h2", "h3"]}],
            },
            {"token": "pB", "exterior_node_tokens": ["b0", "b1", "b2", "b3"], "holes": []},
        ],
        "drivable_area": [{"token": "da0", "polygon_tokens": ["pA", "pB"]}],
    }


def test_drivable_area_of_a_hand_made_map() -> None:
    area = build_drivable_area(_map(), Path("m.json"))
    assert area.area == pytest.approx(100.0 - 4.0 + 16.0, abs=1e-12)
    assert area.contains(shapely.Point(1.0, 1.0)) and not area.contains(shapely.Point(3.0, 3.0))
    from_tuples = shapely.union_all(
        [
            shapely.Polygon(
                [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)],
                [[(2.0, 2.0), (4.0, 2.0), (4.0, 4.0), (2.0, 4.0)]],
            ),
            shapely.Polygon([(20.0, 0.0), (24.0, 0.0), (24.0, 4.0), (20.0, 4.0)]),
        ]
    )
    assert shapely.to_wkb(area) == shapely.to_wkb(from_tuples)


def _edit_node_2(data: dict[str, Any]) -> None:
    del data["node"][2]["y"]


def _edit_node_1(data: dict[str, Any]) -> None:
    data["node"][1] = ["a1", 10.0, 0.0]


def _edit_node_3(data: dict[str, Any]) -> None:
    data["node"][3]["token"] = 5


def _edit_polygon_tokens(data: dict[str, Any]) -> None:
    data["polygon"][1]["exterior_node_tokens"][2] = 7


def _edit_missing_node(data: dict[str, Any]) -> None:
    data["polygon"][1]["exterior_node_tokens"][1] = "zz"


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (_edit_node_2, "m.json: node[2] (token 'a2') lacks field 'y'"),
        (_edit_node_1, "m.json: node[1] is not an object"),
        (_edit_node_3, "m.json: node[3]: token must be a string, got 5"),
        (
            _edit_polygon_tokens,
            "m.json: polygon[1] (token 'pB'): exterior_node_tokens must be a list of tokens "
            "(strings), got ['b0', 'b1', 7, 'b3']",
        ),
        (_edit_missing_node, "m.json: polygon 'pB' names node 'zz', which does not exist"),
    ],
)
def test_a_bad_map_record_is_named(edit: Any, message: str) -> None:
    data = _map()
    edit(data)
    with pytest.raises(DataError) as error:
        build_drivable_area(data, Path("m.json"))
    assert str(error.value) == message


# ---------------------------------------------------------------- the cyclic collector


def test_collector_paused_for_the_block_only() -> None:
    assert gc.isenabled()
    with collector_paused():
        assert not gc.isenabled()
        with collector_paused():
            assert not gc.isenabled()
        assert not gc.isenabled()  # the inner block keeps the outer one's state
    assert gc.isenabled()
    with pytest.raises(RuntimeError), collector_paused():
        raise RuntimeError("inside")
    assert gc.isenabled()
    gc.disable()
    try:
        with collector_paused():
            pass
        assert not gc.isenabled()  # off before, off after
    finally:
        gc.enable()


def test_frozen_heap_for_the_block_only() -> None:
    assert gc.get_freeze_count() == 0
    with frozen_heap():
        assert gc.get_freeze_count() > 0
    assert gc.get_freeze_count() == 0


@pytest.mark.parametrize("workers", [1, 2])
def test_a_conversion_leaves_the_collector_as_it_found_it(
    synthetic_dataroot: Path, tmp_path: Path, workers: int
) -> None:
    from trajbench.converters.common import ConvertConfig

    convert_nuscenes(
        synthetic_dataroot,
        tmp_path / "out",
        splits=("val",),
        config=ConvertConfig(workers=workers),
        progress=False,
    )
    assert gc.isenabled()
    assert gc.get_freeze_count() == 0
