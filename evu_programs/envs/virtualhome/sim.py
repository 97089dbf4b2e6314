"""Lazy access to the evolving-graph simulator that `virtualhome-eval` ships.

Nothing here imports `virtualhome_eval` at module import time. The simulator is always imported
through its package path (`virtualhome_eval.simulation.evolving_graph`): a second import of the
same files under another name (e.g. through a `sys.path` entry) would create a second `Action`
enum, and the executor table would then treat every action as unknown.
"""

from __future__ import annotations

import importlib
import importlib.util
from functools import cache
from pathlib import Path
from types import SimpleNamespace

from evu_programs.errors import MissingDependencyError

__all__ = ["INSTALL_HINT", "DATASET", "package_dir", "dataset_dir", "load_sim"]

INSTALL_HINT = 'virtualhome-eval is not installed; run: pip install -e ".[virtualhome]"'
#: The shipped programs and graphs, relative to the package folder.
DATASET = "dataset/programs_processed_precond_nograb_morepreconds"
_SIM = "virtualhome_eval.simulation.evolving_graph"


def _find_spec(name: str):
    try:
        return importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None


def package_dir() -> Path:
    """The installed `virtualhome_eval` folder, located without importing the package."""
    spec = _find_spec("virtualhome_eval")
    if spec is None or not spec.submodule_search_locations:
        raise MissingDependencyError(INSTALL_HINT)
    return Path(next(iter(spec.submodule_search_locations)))


def dataset_dir() -> Path:
    """The folder holding `executable_programs/` and `init_and_final_graphs/`."""
    return package_dir() / DATASET


@cache
def load_sim() -> SimpleNamespace:
    """The simulator modules: `environment`, `execution`, `scripts`, `utils`."""
    package_dir()  # a clear message when the package is absent
    try:
        modules = {
            name: importlib.import_module(f"{_SIM}.{name}")
            for name in ("environment", "execution", "scripts", "utils")
        }
    except ImportError as exc:
        raise MissingDependencyError(INSTALL_HINT) from exc
    return SimpleNamespace(**modules)
