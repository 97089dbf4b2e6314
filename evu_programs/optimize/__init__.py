"""DSPy optimisers on agent programs, and episode metrics with feedback.

The names load on first use, so that `evu_programs.optimize.config` (which the CLI reads to
make its options) does not import DSPy."""

from typing import TYPE_CHECKING, Any

__all__ = [
    "optimize",
    "OPTIMIZERS",
    "BUDGETS",
    "as_examples",
    "episode_metric",
    "episode_feedback",
    "gepa_metric",
    "step_of",
]

_API = {"optimize", "OPTIMIZERS", "BUDGETS", "as_examples"}


def __getattr__(name: str) -> Any:
    if name not in __all__:
        raise AttributeError(f"module 'evu_programs.optimize' has no attribute {name!r}")
    import importlib

    home = "evu_programs.optimize.api" if name in _API else "evu_programs.optimize.metrics"
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value
    return value


if TYPE_CHECKING:
    from evu_programs.optimize.api import BUDGETS, OPTIMIZERS, as_examples, optimize
    from evu_programs.optimize.metrics import episode_feedback, episode_metric, gepa_metric, step_of
