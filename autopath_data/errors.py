"""Errors raised on bad input. Each names the field or file at fault."""

from __future__ import annotations


class AutoPathError(Exception):
    """Base class for every error this package raises on bad input."""


class ConfigError(AutoPathError, ValueError):
    """A recipe or config value is unknown, of the wrong type, or out of range.

    ``field`` is the dotted path of the offending key (``solver.neural.training.steps``).
    """

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(f"{field}: {message}" if field else message)


class WorldError(AutoPathError, ValueError):
    """A world cannot be built or loaded (no free space, not a map file, ...)."""


class DatasetError(AutoPathError):
    """A dataset store is missing, corrupt, foreign, or of another schema version."""
