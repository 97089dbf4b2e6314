"""Step-level progress: the agent loop reports each finished env step to whoever listens.

A listener is installed per thread of execution with `listening(callback)` (a context variable,
so episodes played in parallel worker threads each report to the listener their thread set);
`report(event)` is a no-op when nobody listens. Listeners must be quick and must not raise."""

from __future__ import annotations

import contextvars
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

__all__ = ["StepEvent", "StepListener", "listening", "report"]


@dataclass(frozen=True)
class StepEvent:
    """One env step just played."""

    episode_id: str
    task: str  # the env's task name, e.g. "find-plant"
    t: int  # 0-based step index
    limit: int  # the episode's step limit
    action: str  # as parsed ("" when no action could be read)
    valid: bool  # the env accepted it
    score: float
    done: bool


StepListener = Callable[[StepEvent], None]
_listener: contextvars.ContextVar[StepListener | None] = contextvars.ContextVar("evu_listener", default=None)


@contextmanager
def listening(callback: StepListener | None) -> Iterator[None]:
    """Send the step events of episodes played inside this block (in this thread) to `callback`."""
    token = _listener.set(callback)
    try:
        yield
    finally:
        _listener.reset(token)


def report(event: StepEvent) -> None:
    """Hand `event` to the listener of the current thread, if any."""
    callback = _listener.get()
    if callback is not None:
        callback(event)
