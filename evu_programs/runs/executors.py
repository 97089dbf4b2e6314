"""How a run's episodes are played: the `Executor` protocol and its registry.

An executor is one backend of `run()`: threads in this process (`ThreadExecutor`, here) or Ray
actors on a cluster (`ray_backend.RayExecutor`). The runner calls the same four methods whatever
the backend, so no code tests a backend's name: `check` (its bad input, before anything starts),
`start_early` (what `evu run` starts before the runner's imports), `start` (its slow starts,
which overlap the LM's: JVMs here, the cluster and its actors there; returns the facts for the
manifest) and `play` (a generator of finished `EpisodeRecord`s). The runner stays the only writer
of the run directory whatever the backend, so resume, reports and exports see the same files.

Backends are registered by name like envs (`"module:attribute"`, imported on first use, so that
Ray is only needed when it is used); `register_executor` adds one of your own. This module
imports nothing heavy (`RunConfig` checks `--backend` against it)."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from evu_programs.errors import EvuError, UnknownNameError

if TYPE_CHECKING:
    import dspy

    from evu_programs.envs.base import EnvSpec, Task
    from evu_programs.program.agent import EvuProgram
    from evu_programs.program.progress import StepListener
    from evu_programs.records import EpisodeRecord
    from evu_programs.runs.config import RunConfig
    from evu_programs.runs.phases import Phases

__all__ = [
    "Executor",
    "Job",
    "ThreadExecutor",
    "get_executor",
    "register_executor",
    "executor_names",
    "thread_episodes",
    "BACKENDS",
]

# name -> its Executor class, or the "module:attribute" path of one
_EXECUTORS: dict[str, str | Callable[[], Executor]] = {
    "threads": "evu_programs.runs.executors:ThreadExecutor",
    "ray": "evu_programs.runs.ray_backend:RayExecutor",
}
BACKENDS = tuple(_EXECUTORS)  # the built-in ones


@dataclass(frozen=True)
class Job:
    """What an executor plays: the run's program and LM, its settings, and whether the LM object
    was given by the caller (then a remote worker gets that object, not a model string)."""

    program: EvuProgram
    lm: dspy.BaseLM
    cfg: RunConfig
    given_lm: bool = False


@runtime_checkable
class Executor(Protocol):
    """One way of playing a run's episodes (see the module docstring)."""

    def check(self, cfg: RunConfig) -> None:
        """Refuse this backend's bad input (one-line `EvuError`) before anything starts."""

    def start_early(self, cfg: RunConfig) -> None:
        """Start what may start before the runner's imports; refuse nothing (the runner checks)."""

    def start(self, spec: EnvSpec, cfg: RunConfig, todo: Sequence[Task], phases: Phases) -> dict[str, Any]:
        """Begin the slow starts of a run of `todo`, in the calling thread; the facts for the
        manifest's `cluster` (empty when there is no cluster)."""

    def play(self, job: Job, todo: Sequence[Task], on_step: StepListener | None) -> Iterator[EpisodeRecord]:
        """Play `todo`, yielding each finished record as it arrives (in any order)."""


def register_executor(name: str, executor: str | Callable[[], Executor], *, replace: bool = False) -> None:
    """Register a backend: `executor` makes an `Executor` (a class, or a "module:attribute" path
    of one, imported on first use). A name taken already is refused unless `replace`."""
    if name in _EXECUTORS and not replace:
        raise EvuError(f"backend {name!r} is registered already: pass replace=True to replace it")
    _EXECUTORS[name] = executor


def executor_names() -> list[str]:
    """All registered backend names."""
    return sorted(_EXECUTORS)


def get_executor(name: str) -> Executor:
    """A fresh executor of backend `name`; an unknown name raises `UnknownNameError`."""
    if name not in _EXECUTORS:
        raise UnknownNameError("backend", name, _EXECUTORS)
    target = _EXECUTORS[name]
    if isinstance(target, str):
        module, attr = target.split(":")
        target = getattr(importlib.import_module(module), attr)
    return target()


def thread_episodes(
    program: EvuProgram,
    todo: Sequence[Task],
    lm: dspy.BaseLM,
    model: str,
    workers: int,
    on_step: StepListener | None = None,
) -> Iterator[EpisodeRecord]:
    """Play `todo` in `workers` threads of this process (the program leases one env per thread)."""
    from concurrent.futures import ThreadPoolExecutor, as_completed

    from evu_programs.runs.episode import play_episode

    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="episode") as pool:
        futures = [pool.submit(play_episode, program, task, lm, model, on_step) for task in todo]
        for future in as_completed(futures):
            yield future.result()


def _first_tasks(spec: EnvSpec, cfg: RunConfig) -> list[Task]:
    """The run's tasks in play order as the runner will choose them (before a resume drops the
    finished ones), so that the early envs load their first tasks while DSPy imports; empty when
    the env cannot list them without a slow start of its own (`EnvSpec.known_tasks`)."""
    from pathlib import Path

    from evu_programs.runs.dispatch import dispatch_order

    known = spec.known_tasks(cfg.split, Path(cfg.split_file) if cfg.split_file else None)
    if not known:
        return []
    return dispatch_order(spec, known[: cfg.limit] if cfg.limit is not None else known, cfg.workers)


class ThreadExecutor:
    """Episodes in `workers` threads of this process; slow envs (JVMs) start before the LM is
    ready, `evu run`'s from before DSPy imports, each loading the task it plays first, and are
    handed to the program's env pool."""

    def check(self, cfg: RunConfig) -> None:
        return None  # nothing of its own to check

    def start_early(self, cfg: RunConfig) -> None:
        from evu_programs.envs.registry import get_spec
        from evu_programs.errors import EvuError

        try:
            spec = get_spec(cfg.env)
            spec.check()
            spec.manifest_facts(**cfg.env_options)  # refuses bad env options
            cfg.check_env(spec)  # a planner the env cannot take: no env is started for it
        except EvuError:
            return
        todo = _first_tasks(spec, cfg)
        n = min(cfg.workers, len(todo)) if todo else min(cfg.workers, cfg.limit or cfg.workers)
        # each early env loads its first task; the later ones (and any spare env, a JVM start that
        # would compete with the imports for the cores) wait for the runner's own start
        self._start_envs(spec, cfg, n, todo[:n])

    def start(self, spec: EnvSpec, cfg: RunConfig, todo: Sequence[Task], phases: Phases) -> dict[str, Any]:
        if todo:  # slow env starts (JVMs) overlap the LM setup that follows
            self._start_envs(spec, cfg, min(cfg.workers, len(todo)), todo)
        return {}

    @staticmethod
    def _start_envs(spec: EnvSpec, cfg: RunConfig, workers: int, todo: Sequence[Task]) -> None:
        from evu_programs.program.envpool import prestart_envs

        prestart_envs(spec, workers, todo, **cfg.env_options)

    def play(self, job: Job, todo: Sequence[Task], on_step: StepListener | None) -> Iterator[EpisodeRecord]:
        return thread_episodes(job.program, todo, job.lm, job.cfg.model, job.cfg.workers, on_step)
