"""DSPy optimisers on agent programs, and episode metrics with feedback."""

from evu_programs.optimize.api import BUDGETS, OPTIMIZERS, as_examples, optimize
from evu_programs.optimize.metrics import episode_feedback, episode_metric, gepa_metric, step_of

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
