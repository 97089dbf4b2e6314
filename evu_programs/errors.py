"""User-facing errors: each carries one line that the CLI prints before exiting with code 2."""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["EvuError", "UnknownNameError", "MissingDependencyError", "MissingDataError"]


class EvuError(Exception):
    """A problem the user can fix (bad name, missing data or package); its message is one line."""


class UnknownNameError(EvuError, KeyError):
    """A name (variant, env, split, model, mode, format) that is not registered."""

    def __init__(self, kind: str, name: str, valid: Iterable[str]):
        self.kind, self.name, self.valid = kind, name, sorted(valid)
        super().__init__(f"unknown {kind} {name!r}; valid: {', '.join(self.valid)}")

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0]


class MissingDependencyError(EvuError, ImportError):
    """An optional package is not installed; the message names the install command."""


class MissingDataError(EvuError, FileNotFoundError):
    """A data file or directory the user pointed at (or that an env needs) does not exist."""
