"""The paper's ScienceWorld setting: 18 of ETO's subtasks and their step limits.

ETO's loader covers 24 subtasks; the paper drops boil, freeze,
measure-melting-point-(known-substance), grow-fruit, chemistry-mix and
identify-life-stages-2. Names here are ScienceWorld's own (`infer_task` form); the limits
are the paper's per-subtask step budgets (ETO-style names map by `scienceworld.utils.infer_task`)."""

from __future__ import annotations

__all__ = ["STEP_LIMITS", "KEPT_SUBTASKS", "UNSEEN_PER_SUBTASK", "SEEN_PER_SUBTASK"]

STEP_LIMITS: dict[str, int] = {
    "change-the-state-of-matter-of": 40,
    "melt": 40,
    "use-thermometer": 30,
    "power-component": 20,
    "power-component-renewable-vs-nonrenewable-energy": 30,
    "test-conductivity": 30,
    "test-conductivity-of-unknown-substances": 30,
    "find-animal": 15,
    "find-living-thing": 15,
    "find-non-living-thing": 15,
    "find-plant": 15,
    "grow-plant": 30,
    "chemistry-mix-paint-secondary-color": 15,
    "chemistry-mix-paint-tertiary-color": 30,
    "lifespan-longest-lived": 10,
    "lifespan-longest-lived-then-shortest-lived": 12,
    "lifespan-shortest-lived": 10,
    "identify-life-stages-1": 30,
}

KEPT_SUBTASKS: tuple[str, ...] = tuple(STEP_LIMITS)

#: unseen = the first 10 test variations (sorted) of each kept subtask (161 in all).
UNSEEN_PER_SUBTASK = 10
#: seen (our rule; the paper's 151 were a random draw) = the first 9 dev variations (sorted)
#: of each kept subtask, or all of them when fewer.
SEEN_PER_SUBTASK = 9
