"""DSPy optimisers on agent programs, and episode metrics with feedback.

The names load on first use, so that `evu_programs.optimize.config` (which the CLI reads to
make its options) does not import DSPy, and `import evu_programs` (which imports this package, see
its docstring) stays cheap."""

from typing import TYPE_CHECKING

from evu_programs.util.lazy import lazy_attributes

#: Where each public name lives.
_HOMES = {
    "optimize": "evu_programs.optimize.api",
    "OPTIMIZERS": "evu_programs.optimize.api",
    "BUDGETS": "evu_programs.optimize.api",
    "as_examples": "evu_programs.optimize.api",
    "episode_metric": "evu_programs.optimize.metrics",
    "episode_feedback": "evu_programs.optimize.metrics",
    "gepa_metric": "evu_programs.optimize.metrics",
    "step_of": "evu_programs.optimize.metrics",
}

__all__ = list(_HOMES)


__getattr__, __dir__ = lazy_attributes(__name__, _HOMES, __all__)


if TYPE_CHECKING:  # the same names for type checkers and IDEs (tests/test_facades.py compares them)
    from evu_programs.optimize.api import BUDGETS as BUDGETS
    from evu_programs.optimize.api import OPTIMIZERS as OPTIMIZERS
    from evu_programs.optimize.api import as_examples as as_examples
    from evu_programs.optimize.api import optimize as optimize
    from evu_programs.optimize.metrics import episode_feedback as episode_feedback
    from evu_programs.optimize.metrics import episode_metric as episode_metric
    from evu_programs.optimize.metrics import gepa_metric as gepa_metric
    from evu_programs.optimize.metrics import step_of as step_of
