"""ScienceWorld engines started ahead of need, one after another, in the background.

`prestart(n)` queues `n` JVM starts on a starter thread (at most `EVU_SW_START_CONCURRENCY`
at a time, default 1, so that starts do not all compete for the cores at once), each
optionally loading the task it will first play. An env asks for its engine with `take()` at
its first reset: it gets a queued start (preferring one that loaded its task; waiting for it
if it is still starting), else it starts one itself. Engines come back through the env that
holds them, which the program layer keeps across runs (`evu_programs.program.envpool`); this
module only counts them (`stats()`), so that no more than `max_engines()` are ever queued."""

from __future__ import annotations

import atexit
import os
import threading
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

__all__ = ["prestart", "take", "release", "shutdown", "stats", "max_engines", "LoadKey"]

#: (task name, variation, simplification) of a task load
LoadKey = tuple[str, int, str]


def max_engines() -> int:
    """The most engines queued ahead of need (`EVU_SW_MAX_ENGINES`, default 4)."""
    return max(1, int(os.environ.get("EVU_SW_MAX_ENGINES", "4")))


def _concurrency() -> int:
    return max(1, int(os.environ.get("EVU_SW_START_CONCURRENCY", "1")))


@dataclass
class _Queued:
    heap: str | None
    load: LoadKey | None
    future: Future = field(default_factory=Future)


class _Starter:
    """The process-wide queue of engine starts."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._queued: list[_Queued] = []
        self._pool: ThreadPoolExecutor | None = None
        self._live: set[Any] = set()
        self.started = 0  # JVM starts in this process, queued or not

    def _start(self, heap: str | None, load: LoadKey | None):  # noqa: ANN202
        from evu_programs.envs.scienceworld.jvm import start_engine

        engine = start_engine(heap)
        with self._lock:
            self.started += 1
            self._live.add(engine)
        if load is not None:
            name, variation, simplification = load
            engine.server.load(name, variation, simplification, False)
        return engine

    def _run(self, item: _Queued) -> None:
        if item.future.set_running_or_notify_cancel():
            try:
                item.future.set_result(self._start(item.heap, item.load))
            except BaseException as exc:  # noqa: BLE001 - handed to whoever takes it
                item.future.set_exception(exc)

    def prestart(self, n: int, heap: str | None, loads: Sequence[LoadKey | None] = ()) -> int:
        with self._lock:
            room = max_engines() - len(self._queued)
            items = [_Queued(heap, loads[i] if i < len(loads) else None) for i in range(min(n, room))]
            self._queued += items
            if items and self._pool is None:
                self._pool = ThreadPoolExecutor(_concurrency(), thread_name_prefix="sw-engine-start")
            for item in items:
                self._pool.submit(self._run, item)
        return len(items)

    def take(self, heap: str | None, load: LoadKey | None = None):  # noqa: ANN202
        """(engine, the task it has loaded and not played yet, or None)."""
        with self._lock:
            mine = [q for q in self._queued if q.heap == heap]
            # a queued start that loads this task, else the one closest to being ready
            item = next((q for q in mine if load is not None and q.load == load), mine[0] if mine else None)
            if item is not None:
                self._queued.remove(item)
        if item is not None:
            try:
                return item.future.result(), item.load
            except Exception:  # noqa: BLE001 - a failed queued start: try once more, here
                pass
        return self._start(heap, None), None

    def forget(self, engine: Any) -> None:
        with self._lock:
            self._live.discard(engine)

    def stats(self) -> dict[str, int]:
        with self._lock:
            return {"started": self.started, "alive": len(self._live), "queued": len(self._queued)}

    def shutdown(self) -> None:
        """Stop queued engines nobody took (engines held by envs are closed by their env)."""
        with self._lock:
            items, self._queued = self._queued, []
        for item in items:
            if item.future.cancel():
                continue
            try:
                engine = item.future.result()
            except Exception:  # noqa: BLE001
                continue
            engine.close()
            self.forget(engine)


_STARTER = _Starter()
atexit.register(_STARTER.shutdown)


def prestart(n: int, heap: str | None = "384m", loads: Sequence[LoadKey | None] = ()) -> int:
    """Queue up to `n` engine starts in the background (capped at `max_engines()` queued);
    `loads[i]` is the task the i-th engine loads once started. Returns how many were queued."""
    return _STARTER.prestart(n, heap, loads) if n > 0 else 0


def take(heap: str | None = "384m", load: LoadKey | None = None):  # noqa: ANN201
    """An engine for an env: a queued one (waiting for it if needed) or a new one; returns
    (engine, the task it has freshly loaded or None)."""
    return _STARTER.take(heap, load)


def release(engine: Any) -> None:
    """Stop `engine` (an env is done with it for good)."""
    try:
        engine.close()
    finally:
        _STARTER.forget(engine)


def stats() -> dict[str, int]:
    """JVM starts in this process, engines alive, and queued starts not yet taken."""
    return _STARTER.stats()


def shutdown() -> None:
    """Stop the queued engines that no env took."""
    _STARTER.shutdown()
