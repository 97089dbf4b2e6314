"""Task choices shared by the benchmarks in this folder."""

from __future__ import annotations

import evu_programs as evu


def one_per_subtask(n: int, split: str = "unseen") -> list[evu.Task]:
    """The first variation of each of the first `n` ScienceWorld subtasks of `split`."""
    chosen, seen = [], set()
    for task in evu.tasks("scienceworld", split=split):
        if task.name not in seen:
            seen.add(task.name)
            chosen.append(task)
    return chosen[:n]
