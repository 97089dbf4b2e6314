"""How a run's episodes are played: threads in this process, or Ray actors on a cluster.

Both are generators of finished `EpisodeRecord`s; the runner is the only writer of the run
directory whatever the backend, so resume, reports and exports see the same files."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed

import dspy

from evu_programs.envs.base import Task
from evu_programs.program.agent import EvuProgram
from evu_programs.program.progress import StepListener
from evu_programs.records import EpisodeRecord
from evu_programs.runs.episode import play_episode

__all__ = ["BACKENDS", "thread_episodes"]

BACKENDS = ("threads", "ray")


def thread_episodes(
    program: EvuProgram,
    todo: Sequence[Task],
    lm: dspy.BaseLM,
    model: str,
    workers: int,
    on_step: StepListener | None = None,
) -> Iterator[EpisodeRecord]:
    """Play `todo` in `workers` threads of this process (the program leases one env per thread)."""
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="episode") as pool:
        futures = [pool.submit(play_episode, program, task, lm, model, on_step) for task in todo]
        for future in as_completed(futures):
            yield future.result()
