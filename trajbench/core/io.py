"""Atomic file output and checked JSON input: the one copy every layer writes through.

A ground module (it imports only :mod:`trajbench.core.errors`):

- :func:`atomic_path` / :func:`atomic_write_bytes` / :func:`atomic_write_json`: a file
  appears under its final name only once complete (temporary name in the same folder,
  then ``os.replace``), with the mode a plainly created file gets
  (:func:`default_file_mode`); on any error nothing half-written is left behind;
- :func:`read_json`: a JSON file, or a one-line :class:`~trajbench.core.errors.DataError`
  naming it;
- :func:`file_sha256`: the hex sha256 of a file's bytes.

:mod:`trajbench.schema` re-exports every name here.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from trajbench.core.errors import DataError


def default_file_mode() -> int:
    """The mode a plainly created file gets (0o666 less the umask); mkstemp gives 0o600."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it into place.

    The file appears under its final name only once complete; on any error the
    temporary file is removed, so nothing half-written is ever left behind.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder + rename."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_json(path: Path, payload: Any, allow_nan: bool = True) -> None:
    """Write ``payload`` as indented, key-sorted JSON, atomically.

    With ``allow_nan=False`` a NaN or infinity (not valid JSON) is refused with a
    :class:`DataError` naming the file, and nothing is written.
    """
    try:
        text = json.dumps(payload, indent=2, sort_keys=True, allow_nan=allow_nan)
    except ValueError as error:
        raise DataError(
            f"{path}: refusing to write a non-finite number into JSON ({error})"
        ) from None
    atomic_write_bytes(path, (text + "\n").encode())


def read_json(path: Path, what: str = "JSON file") -> Any:
    """Parse a JSON file; an unreadable, truncated or invalid file is a one-line DataError."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DataError(f"{path}: {what} not found") from None
    except (OSError, UnicodeDecodeError) as error:
        raise DataError(f"{path}: cannot read the {what} ({error})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        raise DataError(
            f"{path}: the {what} is not valid JSON (truncated or corrupt?): {error}"
        ) from None


def file_sha256(path: Path) -> str:
    """Hex sha256 of a file's bytes (read in 1 MiB chunks)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()
