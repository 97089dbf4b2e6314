"""One place that lists the environments; everything else looks them up by name."""

from __future__ import annotations

import importlib
from functools import cache
from pathlib import Path
from typing import Any

from evu_programs.envs.base import EnvSpec, Task, TextEnv
from evu_programs.errors import UnknownNameError

__all__ = ["env_names", "get_spec", "make_env", "tasks"]

# name -> "module:attribute" of its EnvSpec; modules are imported on first use so that an
# optional env's package is only needed when that env is used.
_SPECS: dict[str, str] = {
    "scienceworld": "evu_programs.envs.scienceworld:SPEC",
    "alfworld": "evu_programs.envs.alfworld:SPEC",
    "virtualhome": "evu_programs.envs.virtualhome:SPEC",
}


def env_names() -> list[str]:
    """All registered environment names."""
    return sorted(_SPECS)


@cache
def get_spec(name: str) -> EnvSpec:
    """The spec of env `name`; an unknown name raises `UnknownNameError`."""
    key = name.strip().lower()
    if key not in _SPECS:
        raise UnknownNameError("env", name, _SPECS)
    module, attr = _SPECS[key].split(":")
    return getattr(importlib.import_module(module), attr)


def make_env(name: str, **options: Any) -> TextEnv:
    """Start a fresh instance of env `name`."""
    return get_spec(name).make_env(**options)


def tasks(
    env: str | EnvSpec, split: str, split_file: str | Path | None = None, limit: int | None = None
) -> list[Task]:
    """The tasks of `split` (or of a `[task, variation]` list file) for env `env` (a name or a spec)."""
    spec = env if isinstance(env, EnvSpec) else get_spec(env)
    if split_file is None and split not in spec.splits:
        raise UnknownNameError(f"{spec.name} split", split, spec.splits)
    found = spec.tasks(split, Path(split_file) if split_file is not None else None)
    return found[:limit] if limit is not None else found
