"""Errors that the CLI turns into a clear message and a non-zero exit."""

from __future__ import annotations


class TrajbenchError(Exception):
    """Base class: a problem the user can fix; the message says what and where."""


class DataError(TrajbenchError):
    """Bad or missing input data. The message names the file and the record."""


class ConfigError(TrajbenchError):
    """An invalid option or configuration value."""


class WeightsUnavailableError(TrajbenchError):
    """Pretrained weights were asked for but are not on this machine."""
