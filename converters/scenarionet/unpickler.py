"""Loading ScenarioNet pickles safely: :class:`RestrictedUnpickler` and :func:`load_pickle`.

A pickle is code. :func:`load_pickle` resolves only the globals in :data:`ALLOWED_GLOBALS`
(numpy array / dtype / scalar reconstruction in both the numpy 1 and numpy 2 spellings,
``collections.defaultdict`` and the builtin value types), refuses anything else with a
:class:`DataError` naming the file and the refused global before any of it can run, and
caps every allocation by :func:`allocation_limit` of the file's size. Only a regular
file is read; after loading, :func:`check_expanded_size` bounds what the object stands
for when every shared reference is expanded (what a converter would build from it).
"""

from __future__ import annotations

import io
import math
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from trajbench.core.errors import DataError
from trajbench.core.io import printable, read_regular_bytes

_BUILTIN_VALUE_TYPES = (
    "list",
    "dict",
    "set",
    "frozenset",
    "tuple",
    "int",
    "float",
    "complex",
    "str",
    "bytes",
    "bytearray",
    "bool",
)
ALLOWED_GLOBALS: frozenset[tuple[str, str]] = frozenset(
    {
        *(
            (module, name)
            for module in ("numpy.core.multiarray", "numpy._core.multiarray")
            for name in ("_reconstruct", "scalar")
        ),
        # protocol 5 pickles an array as _frombuffer(bytes, dtype, shape, order): a view of
        # bytes already in the file, no code run (object dtypes are refused)
        ("numpy.core.numeric", "_frombuffer"),
        ("numpy._core.numeric", "_frombuffer"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("collections", "defaultdict"),
        # value constructors: defaultdict factories (defaultdict(list)) and protocol-2 sets
        *(("builtins", name) for name in _BUILTIN_VALUE_TYPES),
        ("_codecs", "encode"),  # protocol 2 writes bytes as _codecs.encode(text, "latin1")
    }
)


def _resolve_global(module: str, name: str) -> Any:
    import builtins
    import collections

    if module in ("numpy.core.multiarray", "numpy._core.multiarray"):
        try:  # numpy >= 2 spells it numpy._core; numpy 1.26 ships a shim of that name
            from numpy._core import multiarray
        except ImportError:  # pragma: no cover - numpy < 1.26
            from numpy.core import multiarray  # type: ignore[no-redef]
        return getattr(multiarray, name)
    if name == "_frombuffer":
        return _frombuffer
    if module == "numpy":
        return getattr(np, name)
    if module == "collections":
        return collections.defaultdict
    if module == "_codecs":
        import codecs

        return codecs.encode
    return getattr(builtins, name)


def _frombuffer(buffer: Any, dtype: Any, shape: Any, order: str) -> np.ndarray:
    """numpy's protocol-5 array constructor, limited to plain (non-object) dtypes."""
    kind = np.dtype(dtype)
    if kind.hasobject:
        raise DataError(f"refused an array of dtype {kind} from a buffer (objects)")
    if order not in ("C", "F"):
        raise DataError(f"refused an array of memory order {order!r}")
    return np.frombuffer(buffer, dtype=kind).reshape(shape, order="C" if order == "C" else "F")


ALLOCATION_FACTOR = 16  # a pickle may build at most this many bytes per byte of file ...
ALLOCATION_SLACK = 1 << 20  # ... plus 1 MiB


def allocation_limit(file_size: int) -> int:
    """Bytes one allocation of an unpickled object may take: ``1 MiB + 16 * file size``.

    A ScenarioNet pickle *stores* its arrays (their bytes are in the file), so nothing
    in it needs more; ``bytearray(10**10)`` in a 26-byte file is an attack.
    """
    return ALLOCATION_SLACK + ALLOCATION_FACTOR * int(file_size)


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler that resolves only :data:`ALLOWED_GLOBALS`; anything else is refused.

    Refusing in ``find_class`` means a malicious reference (``os.system``,
    ``builtins.eval``, ...) is never even imported, let alone called. The allowed
    constructors that can allocate by a number (``bytes(n)``, ``bytearray(n)``,
    ``numpy.ndarray(shape, dtype)``, ``_reconstruct``, ``scalar``) are wrapped so that one
    allocation above ``max_bytes`` (see :func:`allocation_limit`) is refused too.
    """

    def __init__(self, handle: Any, where: str, max_bytes: int | None = None) -> None:
        super().__init__(handle)
        self.where = where
        self.max_bytes = max_bytes

    def _check_size(self, what: str, nbytes: int) -> None:
        if self.max_bytes is not None and nbytes > self.max_bytes:
            raise DataError(
                f"{self.where}: refused to allocate {what} of {nbytes} bytes, more than the "
                f"{self.max_bytes} bytes a file of this size can hold (1 MiB + {ALLOCATION_FACTOR}x "
                "its size); a ScenarioNet pickle stores its data, so this file is malformed or hostile"
            )

    def _array_bytes(self, shape: Any, dtype: Any) -> int:
        try:
            dims = [int(shape)] if isinstance(shape, int) else [int(d) for d in shape]
            itemsize = int(np.dtype(dtype).itemsize)
        except (TypeError, ValueError, OverflowError):
            return 0  # numpy itself refuses what is not a shape / dtype
        return math.prod(max(d, 0) for d in dims) * itemsize

    def _sized_builtin(self, make: Any, name: str) -> Any:
        def build(*args: Any) -> Any:
            if args and isinstance(args[0], int) and not isinstance(args[0], bool):
                self._check_size(f"{name}({args[0]})", args[0])
            return make(*args)

        return build

    def _guarded_numpy(self, name: str, real: Any) -> Any:
        def new_array(shape: Any, dtype: Any = float, *args: Any, **kwargs: Any) -> Any:
            self._check_size(f"numpy.ndarray of shape {shape!r}", self._array_bytes(shape, dtype))
            return np.ndarray(shape, dtype, *args, **kwargs)

        if name == "ndarray":
            return new_array

        def reconstruct(subtype: Any, shape: Any, dtype: Any) -> Any:
            if subtype is not self._ndarray:
                raise DataError(
                    f"{self.where}: refused to reconstruct an array of type {subtype!r}"
                )
            self._check_size(f"numpy array of shape {shape!r}", self._array_bytes(shape, dtype))
            return real(np.ndarray, shape, dtype)

        def scalar(dtype: Any, *args: Any) -> Any:
            self._check_size("numpy scalar", self._array_bytes((1,), dtype))
            return real(dtype, *args)

        return reconstruct if name == "_reconstruct" else scalar

    def find_class(self, module: str, name: str) -> Any:
        module = "builtins" if module == "__builtin__" else module  # protocol 0-2 spelling
        if (module, name) not in ALLOWED_GLOBALS:
            raise DataError(
                f"{self.where}: refused to load global {module}.{name}: a ScenarioNet pickle "
                "holds only builtins, numpy arrays and defaultdicts, so this file is not a "
                "ScenarioNet scenario (or was tampered with); nothing of it was run"
            )
        target = _resolve_global(module, name)
        if module == "builtins" and name in ("bytes", "bytearray"):
            return self._sized_builtin(target, name)
        if module == "numpy" and name == "ndarray":
            return self._ndarray
        if module != "numpy" and name in ("_reconstruct", "scalar"):
            return self._guarded_numpy(name, target)
        if module == "_codecs":
            return _latin1_encode
        return target

    @property
    def _ndarray(self) -> Any:
        cached = self.__dict__.get("_ndarray_factory")
        if cached is None:
            cached = self._guarded_numpy("ndarray", np.ndarray)
            self.__dict__["_ndarray_factory"] = cached
        return cached


def _latin1_encode(text: Any, encoding: str = "latin1", *args: Any) -> bytes:
    """``_codecs.encode`` as protocol 2 uses it for bytes (latin-1 only)."""
    if encoding not in ("latin1", "latin-1") or not isinstance(text, str):
        raise DataError(
            f"refused _codecs.encode with encoding {encoding!r}: only latin-1 text is allowed"
        )
    return text.encode("latin-1")


MAX_DEPTH = 32  # nesting of containers; a scenario is about 5 deep
EXPANDED_SLACK = 1 << 20  # values an expanded object may count beyond its file's size


def check_expanded_size(value: Any, file_size: int, where: str) -> None:
    """Refuse an object that nests deeper than :data:`MAX_DEPTH` or that, with every shared
    reference expanded, holds more than ``1 Mi + file size`` values (array elements,
    container items).

    A pickle can refer to one list many times (``a = [0] * 1000; b = [a] * 1000; ...``):
    9 kB that a converter turns into a billion-element array. Each value of a genuine
    ScenarioNet file is stored in it (at least one byte each), so the bound holds for
    every real file. The walk is iterative and stops at the bound.
    """
    limit = EXPANDED_SLACK + int(file_size)
    count = 0
    stack: list[tuple[Any, int]] = [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise DataError(
                f"{where}: containers nested deeper than {MAX_DEPTH} levels; a ScenarioNet "
                "scenario is a few levels deep, so this file is malformed or hostile"
            )
        if isinstance(item, np.ndarray):
            count += int(item.size)
            if item.dtype.hasobject:
                stack.extend((v, depth + 1) for v in item.reshape(-1).tolist())
        elif isinstance(item, dict):
            count += len(item)
            stack.extend((v, depth + 1) for v in item.values())
            stack.extend((k, depth + 1) for k in item if not isinstance(k, (str, bytes, int)))
        elif isinstance(item, (list, tuple, set, frozenset)):
            count += len(item)
            stack.extend((v, depth + 1) for v in item if not isinstance(v, (int, float, str)))
        else:
            count += 1
        if count > limit:
            raise DataError(
                f"{where}: with its shared references expanded the object holds more than "
                f"{limit} values (the limit: 1 Mi + one per byte of the file); a ScenarioNet "
                "pickle stores each value, so this file is malformed or hostile"
            )


def load_pickle(path: Path) -> Any:
    """Load one pickle with :class:`RestrictedUnpickler`; errors name the file.

    Only a regular file is read (never a FIFO or a device); it is read into memory first,
    so the unpickler reads from a buffer of known size, allocations are capped by
    :func:`allocation_limit` of that size and the result by :func:`check_expanded_size`.
    """
    path = Path(path)
    where = printable(path)
    data = read_regular_bytes(path, "pickle")
    try:
        loaded = RestrictedUnpickler(io.BytesIO(data), where, allocation_limit(len(data))).load()
        check_expanded_size(loaded, len(data), where)
        return loaded
    except DataError as error:
        message = str(error)
        if not message.startswith(where):
            message = f"{where}: {message}"
        raise DataError(message) from None
    except MemoryError:
        raise DataError(
            f"{where}: not a readable pickle (it asks for more memory than there is)"
        ) from None
    except RecursionError:
        raise DataError(f"{where}: not a readable pickle (nested too deeply)") from None
    except Exception as error:  # truncated or not a pickle at all
        raise DataError(
            f"{where}: not a readable pickle ({type(error).__name__}: {printable(error)})"
        ) from None
