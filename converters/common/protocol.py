"""The :class:`Converter` protocol: what a data source's converter gives the CLI.

A new dataset is a package under ``converters/<name>/`` that exports an object
implementing this protocol (by convention ``CONVERTER``), plus one
:class:`~trajbench.core.sources.SourceSpec` entry in
:data:`trajbench.core.sources.SOURCES` naming it. ``trajbench convert --source <name>``
then resolves it with :func:`load_converter` and calls :meth:`Converter.convert`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from trajbench.converters.common.config import ConvertConfig
from trajbench.core.errors import ConfigError
from trajbench.core.sources import source_spec


@runtime_checkable
class Converter(Protocol):
    """One source's conversion to trajbench shards.

    - ``name``: the registry name (``--source``) and the manifest's ``source``.
    - ``option_names``: the source-specific options :meth:`convert` takes (the CLI
      passes only these; e.g. ScenarioNet's ``split_mode``).
    - :meth:`convert` writes ``out/<split>/shard-*.parquet``, the maps and
      ``out/manifest.json`` (through :func:`trajbench.converters.common.run_conversion`: resumable,
      atomic, input checked before the first write) and returns the manifest.
    """

    name: str
    option_names: tuple[str, ...]

    def convert(
        self,
        source: Path,
        out: Path,
        *,
        version: str,
        splits: Sequence[str],
        config: ConvertConfig,
        progress: bool,
        log: Callable[[str], None],
        options: Mapping[str, Any],
    ) -> dict[str, Any]: ...


def load_converter(name: str) -> Converter:
    """The converter registered as ``name`` (:data:`trajbench.core.sources.SOURCES`)."""
    spec = source_spec(name)
    module_name, _, attribute = spec.converter.partition(":")
    converter = getattr(importlib.import_module(module_name), attribute)
    if not isinstance(converter, Converter) or converter.name != name:
        raise ConfigError(f"source {name!r}: {spec.converter} is not a Converter named {name!r}")
    return converter
