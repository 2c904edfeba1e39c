"""Plug-ins: a factory named ``package.module:factory`` or by an entry point of a group."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from importlib import metadata
from typing import Any

from trajbench.core.errors import ConfigError


def load_factory(name: str, group: str, what: str) -> Callable[..., Any] | None:
    """The callable ``name`` names: ``package.module:factory`` (imported), else the entry
    point of ``group`` called ``name``; None when it is neither. A module that does not
    import, or an attribute that is not callable, is a :class:`ConfigError` beginning
    with ``what`` (e.g. ``"--model x:y"``)."""
    if ":" in name:
        module_name, _, attribute = name.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as error:
            raise ConfigError(
                f"{what}: cannot import {module_name!r} ({error}); put its package on "
                "PYTHONPATH or pip install it (docs/extending.md)"
            ) from error
        factory = getattr(module, attribute, None)
        if not callable(factory):
            raise ConfigError(f"{what}: {module_name} has no callable {attribute!r}")
        return factory  # type: ignore[no-any-return]
    for entry in metadata.entry_points(group=group):
        if entry.name == name:
            loaded = entry.load()
            return loaded  # type: ignore[no-any-return]
    return None
