"""A pool of env instances so one program can play episodes in several threads at once."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from evu_programs.envs.base import TextEnv

__all__ = ["EnvPool"]


class EnvPool:
    """Leases idle envs (starting one when none is idle); closes them all on close()."""

    def __init__(self, factory: Callable[[], TextEnv]):
        self._factory = factory
        self._idle: list[TextEnv] = []
        self._all: list[TextEnv] = []
        self._lock = threading.Lock()

    @contextmanager
    def lease(self) -> Iterator[TextEnv]:
        with self._lock:
            env = self._idle.pop() if self._idle else None
        if env is None:
            env = self._factory()
            with self._lock:
                self._all.append(env)
        broken = False
        try:
            yield env
        except BaseException:
            broken = True  # an env that raised mid-episode may be in any state: do not reuse it
            raise
        finally:
            with self._lock:
                if broken:
                    self._all.remove(env)
                else:
                    self._idle.append(env)
            if broken:
                env.close()

    @property
    def size(self) -> int:
        return len(self._all)

    def close(self) -> None:
        with self._lock:
            envs, self._all, self._idle = self._all, [], []
        for env in envs:
            env.close()
