"""Package facades that import their members' home modules on first use (PEP 562).

    __getattr__, __dir__ = lazy_attributes(__name__, {"run": "evu_programs.runs.runner"}, __all__)

The facade's namespace keeps each loaded value, so later lookups skip `__getattr__`."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Iterable, Mapping
from typing import Any

__all__ = ["lazy_attributes"]


def lazy_attributes(
    package: str, homes: Mapping[str, str], public: Iterable[str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The `__getattr__` and `__dir__` of package `package`: a name of `homes` is read from its
    home module (imported then) and kept in the package's namespace; any other name raises
    `AttributeError` as a plain module would."""
    names = list(public)

    def __getattr__(name: str) -> Any:
        home = homes.get(name)
        if home is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(home), name)
        setattr(sys.modules[package], name, value)  # later lookups skip this function
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(names))

    return __getattr__, __dir__
