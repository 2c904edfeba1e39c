"""Atomic file output and checked JSON input: the one copy every layer writes through.

A ground module (it imports only :mod:`trajbench.core.errors`):

- :func:`atomic_path` / :func:`atomic_write_bytes` / :func:`atomic_write_json`: a file
  appears under its final name only once complete (temporary name in the same folder,
  then ``os.replace``), with the mode a plainly created file gets
  (:func:`default_file_mode`); on any error nothing half-written is left behind;
- :func:`read_regular_bytes`: the bytes of a regular file (never a FIFO or a device),
  its size known and bounded before reading;
- :func:`read_json`: a JSON file, or a one-line :class:`~trajbench.core.errors.DataError`
  naming it; duplicate keys and too deep nesting (a RecursionError) are refused;
- :func:`check_file_name`: a name taken from input that becomes a file name is a plain
  name (no folder, no ``..``, at most :data:`MAX_FILE_NAME` characters), or a DataError;
- :func:`output_lock`: an exclusive lock on an output folder for one writer;
- :func:`check_seed`: a seed in the range numpy and torch accept;
- :func:`printable`: a string with its control characters escaped, for messages;
- :func:`file_sha256`: the hex sha256 of a file's bytes.

:mod:`trajbench.schema` re-exports every name here.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import re
import stat
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from trajbench.core.errors import ConfigError, DataError

MAX_FILE_NAME = 100  # characters of a name from input used as a file name
MAX_READ_BYTES = 1 << 34  # 16 GiB: far above any input file (the largest map is ~400 MB)
LOCK_FILE = ".trajbench.lock"
_SAFE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")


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


def printable(text: object) -> str:
    """``str(text)`` with every non-printable character (terminal escapes, newlines,
    bidirectional overrides) written as its Python escape, so input cannot steer a terminal."""
    value = str(text)
    if value.isprintable():
        return value
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in value)


def read_regular_bytes(path: Path, what: str = "file", max_bytes: int = MAX_READ_BYTES) -> bytes:
    """The bytes of ``path``, which must be a regular file of at most ``max_bytes``.

    A FIFO, a socket or a device (``/dev/zero`` behind a symlink) is refused before it is
    read, so a read never blocks or runs without limit; the file is opened non-blocking
    and read up to the size ``fstat`` reports.
    """
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise DataError(f"{printable(path)}: {what} not found") from None
    except OSError as error:
        raise DataError(f"{printable(path)}: cannot read the {what} ({error.strerror})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise DataError(
                f"{printable(path)}: the {what} is not a regular file (a FIFO, device or socket); "
                "only regular files are read"
            )
        if info.st_size > max_bytes:
            raise DataError(
                f"{printable(path)}: the {what} is {info.st_size} bytes, more than the "
                f"{max_bytes} bytes allowed"
            )
        chunks = []
        left = info.st_size
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 24))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
        return b"".join(chunks)
    except OSError as error:
        raise DataError(f"{printable(path)}: cannot read the {what} ({error.strerror})") from None
    finally:
        os.close(fd)


def _unique_keys(where: str) -> Any:
    def build(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        record = dict(pairs)
        if len(record) != len(pairs):
            seen: set[str] = set()
            for key, _ in pairs:
                if key in seen:
                    raise DataError(
                        f"{where}: duplicate key {printable(repr(key))} in one JSON object "
                        "(which value is meant is ambiguous)"
                    )
                seen.add(key)
        return record

    return build


def parse_json_text(
    text: str | bytes, where: str, what: str = "JSON file", hook: Any = None, short: bool = False
) -> Any:
    """Parse JSON text from ``where``; duplicate keys and deep nesting are DataErrors.

    ``hook`` is an ``object_pairs_hook`` that replaces the duplicate-key check (it must
    do its own); ``short`` words a syntax error as ``invalid JSON (...)``.
    """
    try:
        return json.loads(text, object_pairs_hook=hook or _unique_keys(where))
    except json.JSONDecodeError as error:
        if short:
            raise DataError(f"{where}: invalid JSON ({error})") from None
        raise DataError(
            f"{where}: the {what} is not valid JSON (truncated or corrupt?): {error}"
        ) from None
    except UnicodeDecodeError as error:
        raise DataError(f"{where}: the {what} is not UTF-8 text ({error})") from None
    except RecursionError:
        raise DataError(
            f"{where}: the {what} nests too deeply (objects and lists within one another "
            "beyond what the parser follows); no valid file does"
        ) from None


def read_json(path: Path, what: str = "JSON file") -> Any:
    """Parse a JSON file; an unreadable, truncated, invalid, deeply nested file or one with
    a duplicate key in an object is a one-line DataError; only regular files are read."""
    path = Path(path)
    return parse_json_text(read_regular_bytes(path, what), printable(path), what)


def is_file_name(name: object) -> bool:
    """Whether ``name`` passes :func:`check_file_name`."""
    return isinstance(name, str) and len(name) <= MAX_FILE_NAME and bool(_SAFE_NAME.fullmatch(name))


MAX_SEED = 2**32 - 1  # numpy's and torch's seeding take 0 .. 2^32 - 1


def check_seed(value: int, name: str = "--seed") -> int:
    """``value`` if it is an integer seed in 0 .. :data:`MAX_SEED`, else a ConfigError."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SEED:
        raise ConfigError(
            f"{name} must be an integer in 0..{MAX_SEED}, got {printable(repr(value))}"
        )
    return value


def check_file_name(name: str, what: str, where: str) -> str:
    """``name`` if it is safe as one file name, else a DataError naming ``where``.

    Safe: letters, digits, ``_``, ``-`` and ``.``, not starting with ``.`` or ``-``, at
    most :data:`MAX_FILE_NAME` characters, so it can name no folder (``/``, ``..``), no
    hidden file and no absolute path, and fits every file system.
    """
    if not is_file_name(name):
        shown = printable(repr(name if len(str(name)) <= 120 else str(name)[:120] + "..."))
        raise DataError(
            f"{where}: {what} {shown} cannot name a file: use letters, digits, '_', '-' and "
            f"'.' (not first), at most {MAX_FILE_NAME} characters"
        )
    return name


@contextlib.contextmanager
def output_lock(folder: Path, command: str) -> Iterator[Path]:
    """Hold an exclusive lock on output ``folder`` (created if missing) while writing.

    The lock is ``folder/.trajbench.lock`` under ``flock``; it goes away with the process
    (a killed writer holds nothing). A second writer is refused with a ConfigError that
    names the holder (its command, process id and start time) instead of waiting.
    Yields the lock file's path. When the body fails, a lock file this call created goes
    again, and so does the folder when this call created it and it is empty.
    """
    folder = Path(folder)
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_FILE
    lock_created = not path.exists()
    fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), default_file_mode())
    finished = False
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 512, 0).decode("utf-8", "replace").strip() or "unknown"
            raise ConfigError(
                f"{printable(folder)} is in use by another writer ({printable(holder)}); wait for "
                "it to finish or use another output folder"
            ) from None
        started = time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime())
        argv = " ".join(os.path.basename(a) if i == 0 else a for i, a in enumerate(sys.argv[:4]))
        os.ftruncate(fd, 0)
        os.pwrite(
            fd, f"trajbench {command}, pid {os.getpid()}, since {started} ({argv})".encode(), 0
        )
        yield path
        finished = True
    finally:
        if lock_created and not finished:
            # a writer that failed (a refusal, say) leaves no lock file it made, nor the
            # folder when it made that and nothing else is in it
            with contextlib.suppress(OSError):
                path.unlink()
                if created:
                    folder.rmdir()
        os.close(fd)  # releases the flock


def file_sha256(path: Path) -> str:
    """Hex sha256 of a file's bytes (read in 1 MiB chunks)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()
