"""Sample rows as flat NumPy column buffers: what the checks and the table builder share.

:class:`FlatRows` flattens every column of a list of sample dicts once
(:func:`flat_numbers`: a numeric list column's values cast to its dtype and joined in
row-major order; :func:`flat_string_lists`; :func:`scalars`); a column whose values do
not have the plain forms a converter writes is left to the value-by-value paths
(``None`` in its slot). The optional columns the rows hold
(:mod:`trajbench.schema.optional`) are flattened the same way, once, for both the
checks and the table builder.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from itertools import chain
from typing import Any

import numpy as np
import pyarrow as pa

from trajbench.core.arrays import NDArrayAny
from trajbench.schema.columns import COLUMNS, STRING_COLUMNS, STRING_LISTS, list_dtypes
from trajbench.schema.optional import OPTIONAL_SCALARS, optional_dtype, present_optional
from trajbench.schema.precision import DEFAULT_FLOAT_TYPE

MAX_OFFSET = 2**31 - 1  # int32 offsets of Arrow's list and string arrays


class FlatRows:
    """The rows' columns as flat NumPy buffers (``None`` where a column keeps pyarrow's path).

    ``lists[name]`` = (values of all rows cast to the column's dtype, of the shard's
    float type for the float columns, and concatenated; values per row),
    ``string_lists[name]`` = (all strings as one pyarrow string array; strings per row),
    ``scalars[name]`` = one array of the rows' values; ``values[name]`` = the column as
    given. ``optional[name]`` / ``optional_scalars[name]``: the same forms of each
    optional column the first row holds (absent where a row lacks it).
    """

    def __init__(
        self, rows: Sequence[Mapping[str, Any]], float_type: str = DEFAULT_FLOAT_TYPE
    ) -> None:
        self.count = len(rows)
        self.rows = rows
        self.float_type = float_type
        self.dtypes = list_dtypes(float_type)
        self.values: dict[str, list[Any]] = {}
        self.lists: dict[str, tuple[NDArrayAny, NDArrayAny] | None] = {}
        self.string_lists: dict[str, tuple[pa.Array, NDArrayAny] | None] = {}
        self.scalars: dict[str, NDArrayAny | None] = {}
        self.complete = True  # every row has every column
        self.optional: dict[str, tuple[NDArrayAny, NDArrayAny] | None] = {}
        self.optional_scalars: dict[str, NDArrayAny | None] = {}
        self._flatten_optional()
        for name in COLUMNS:
            try:
                values = [row[name] for row in rows]
            except KeyError:
                self.complete = False
                return
            self.values[name] = values
            if name in self.dtypes:
                self.lists[name] = flat_numbers(values, self.dtypes[name])
            elif name in STRING_LISTS:
                self.string_lists[name] = flat_string_lists(values)
            elif name not in STRING_COLUMNS:
                self.scalars[name] = scalars(values)

    def _flatten_optional(self) -> None:
        if not self.rows:
            return
        for name in present_optional(self.rows[0]):
            try:
                values = [row[name] for row in self.rows]
            except KeyError:  # check_optional_presence names the row
                continue
            if name in OPTIONAL_SCALARS:
                self.optional_scalars[name] = scalars(values)
            else:
                self.optional[name] = flat_numbers(values, optional_dtype(name, self.float_type))


def flat_numbers(values: list[Any], dtype: Any) -> tuple[NDArrayAny, NDArrayAny] | None:
    """(values of all rows cast to ``dtype`` and concatenated, values per row), or None.

    One ``np.concatenate(values, dtype=dtype, casting="unsafe")``: each row's array is
    cast as ``np.asarray(value, dtype)`` casts it and the rows are joined along their
    first axis, which needs the same trailing shape in every row, so that the values
    per row are ``len(value) * prod(trailing shape)``. None (pyarrow's value-by-value
    path) where the rows do not have that form (no rows, scalars, mixed ranks).
    """
    if not values:
        return None
    try:
        data = np.concatenate(values, dtype=dtype, casting="unsafe")
    except (TypeError, ValueError):
        return None
    if data.ndim == 0 or data.size > MAX_OFFSET:
        return None
    per_item = int(np.prod(data.shape[1:], dtype=np.int64))
    sizes = np.fromiter(map(len, values), dtype=np.int64, count=len(values)) * per_item
    return data.reshape(-1), sizes


def flat_string_lists(values: list[Any]) -> tuple[pa.Array, NDArrayAny] | None:
    """(string array of all strings, strings per row) of a list-of-strings column, or None.

    None unless every row's value is a list of ``str``.
    """
    if not all(type(v) is list for v in values):
        return None
    strings = string_array(list(chain.from_iterable(values)))
    if strings is None:
        return None
    return strings, np.fromiter(map(len, values), dtype=np.int64, count=len(values))


def scalars(values: list[Any]) -> NDArrayAny | None:
    """The values of a numeric scalar column as one 1-D array, or None."""
    try:
        array = np.asarray(values)
    except (TypeError, ValueError):
        return None
    if array.ndim != 1 or array.dtype.kind not in "iuf":
        return None
    return array


def offsets(sizes: NDArrayAny) -> pa.Buffer:
    """int32 offsets ``0, s_0, s_0 + s_1, ...`` of the per-row sizes."""
    out = np.zeros(len(sizes) + 1, dtype=np.int32)
    np.cumsum(sizes, out=out[1:])
    return pa.py_buffer(out)


def string_array(values: list[Any]) -> pa.Array | None:
    """A pyarrow string array of ``values`` from their UTF-8 bytes, or None (not all str)."""
    try:
        text = "".join(values)
    except TypeError:
        return None
    if text.isascii():
        data = text.encode("ascii")
        sizes = np.fromiter(map(len, values), dtype=np.int64, count=len(values))
    else:
        try:
            encoded = [v.encode("utf-8") for v in values]
        except UnicodeEncodeError:
            return None
        data = b"".join(encoded)
        sizes = np.fromiter(map(len, encoded), dtype=np.int64, count=len(encoded))
    if len(data) > MAX_OFFSET:
        return None
    return pa.Array.from_buffers(
        pa.string(), len(values), [None, offsets(sizes), pa.py_buffer(data)]
    )
