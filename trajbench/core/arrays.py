"""NumPy array type aliases for annotations (as av2-api names them).

``NDArrayFloat`` is float64, the dtype every metric and geometry function computes in;
``NDArrayFloat32`` the shards' stored coordinates; ``NDArrayNumber`` any float array a
function accepts and converts itself.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

NDArrayFloat = npt.NDArray[np.float64]
NDArrayFloat32 = npt.NDArray[np.float32]
NDArrayNumber = npt.NDArray[np.floating[Any]]
NDArrayInt = npt.NDArray[np.int64]
NDArrayBool = npt.NDArray[np.bool_]
NDArrayAny = npt.NDArray[Any]

__all__ = [
    "NDArrayAny",
    "NDArrayBool",
    "NDArrayFloat",
    "NDArrayFloat32",
    "NDArrayInt",
    "NDArrayNumber",
]
