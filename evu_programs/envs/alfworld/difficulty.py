"""Difficulty labels from the length of the expert plan, in subgoals.

How subgoals are counted: a subgoal is one high-level ALFRED action of the kinds
GotoLocation, PickupObject, PutObject, CleanObject, HeatObject, CoolObject, ToggleObject and
SliceObject. Opening or closing a receptacle, looking, examining, inventory and help are part
of a subgoal's execution, not subgoals of their own (ALFRED's `high_pddl` plans have no such
entries either), and ALFRED's closing `NoOp` is not counted.

- Downloaded games: the entries of `traj_data["plan"]["high_pddl"]` whose
  `discrete_action.action` is one of the kinds above.
- Generated games: our generator writes the same `plan.high_pddl` list from the planner's
  walkthrough (one entry per subgoal command), so the same rule reads them.
- If a traj_data has no plan, the walkthrough commands are counted with `subgoals_in_commands`.

The buckets are the paper's (Appendix H): 0-4, 5-8, 9-12 and 13-16 subgoals; longer plans
get the label "17+" (outside the paper's range), and an unknown length gets "unknown".
"""

from __future__ import annotations

import hashlib
import random
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

from evu_programs.envs.text import normalise

if TYPE_CHECKING:
    from evu_programs.envs.base import Task

__all__ = [
    "SUBGOAL_ACTIONS",
    "BUCKETS",
    "command_subgoal",
    "subgoals_in_commands",
    "subgoals_in_traj",
    "difficulty_label",
    "stratified_sample",
]

SUBGOAL_ACTIONS: frozenset[str] = frozenset(
    {
        "GotoLocation",
        "PickupObject",
        "PutObject",
        "CleanObject",
        "HeatObject",
        "CoolObject",
        "ToggleObject",
        "SliceObject",
    }
)

#: (label, lowest, highest) subgoal counts, inclusive.
BUCKETS: tuple[tuple[str, int, int], ...] = (("0-4", 0, 4), ("5-8", 5, 8), ("9-12", 9, 12), ("13-16", 13, 16))

# First word(s) of an engine command -> the ALFRED action it performs.
_COMMAND_ACTIONS: tuple[tuple[str, str], ...] = (
    ("go to ", "GotoLocation"),
    ("take ", "PickupObject"),
    ("move ", "PutObject"),
    ("put ", "PutObject"),
    ("clean ", "CleanObject"),
    ("heat ", "HeatObject"),
    ("cool ", "CoolObject"),
    ("use ", "ToggleObject"),
    ("slice ", "SliceObject"),
    ("open ", "OpenObject"),
    ("close ", "CloseObject"),
    ("examine ", "Examine"),
)


def command_subgoal(command: str) -> str | None:
    """The ALFRED high-level action a text command performs, if it is a subgoal kind."""
    text = normalise(command) + " "
    for prefix, action in _COMMAND_ACTIONS:
        if text.startswith(prefix):
            return action if action in SUBGOAL_ACTIONS else None
    return None


def subgoals_in_commands(commands: Iterable[str]) -> int:
    """Number of subgoals in a sequence of engine commands (e.g. a walkthrough)."""
    return sum(1 for c in commands if command_subgoal(c) is not None)


def subgoals_in_traj(traj_data: Mapping[str, Any]) -> int | None:
    """Number of subgoals in a traj_data's `plan.high_pddl`, or None when it has no plan."""
    plan = traj_data.get("plan") or {}
    high = plan.get("high_pddl") if isinstance(plan, Mapping) else None
    if not isinstance(high, list):
        return None
    count = 0
    for entry in high:
        action = ((entry or {}).get("discrete_action") or {}).get("action")
        if action in SUBGOAL_ACTIONS:
            count += 1
    return count


def difficulty_label(subgoals: int | None) -> str:
    """The paper's bucket for a subgoal count ("0-4", "5-8", "9-12", "13-16"), else "17+"/"unknown"."""
    if subgoals is None or subgoals < 0:
        return "unknown"
    for label, low, high in BUCKETS:
        if low <= subgoals <= high:
            return label
    return "17+"


def stratified_sample(tasks: Sequence[Task], n: int, seed: int = 0) -> tuple[list[Task], dict[str, int]]:
    """`n` tasks spread evenly over the paper's four buckets (its 200: 50 each), drawn with
    `seed` (a SHA-256 seed: the same in every process), in the tasks' order; a bucket with fewer
    tasks gives all it has and the others make up the rest where they can. Returns the tasks and
    how many each bucket gave."""
    by_level: dict[str, list[Task]] = {label: [] for label, _, _ in BUCKETS}
    for task in tasks:
        level = str((task.data or {}).get("difficulty"))
        if level in by_level:
            by_level[level].append(task)
    rng = random.Random(int.from_bytes(hashlib.sha256(f"difficulty/{seed}".encode()).digest()[:8], "big"))
    pools = {level: rng.sample(found, len(found)) for level, found in by_level.items()}
    take = {level: 0 for level in pools}
    left = n
    while left > 0:  # deal one task at a time to the buckets that still have some
        open_levels = [lv for lv in pools if take[lv] < len(pools[lv])]
        if not open_levels:
            break
        for level in open_levels:
            if left == 0:
                break
            take[level] += 1
            left -= 1
    chosen = {id(t) for level in pools for t in pools[level][: take[level]]}
    return [t for t in tasks if id(t) in chosen], take
