"""A pool of env instances so one program can play episodes in several threads at once."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from evu_programs.envs.base import EnvSpec, TextEnv

__all__ = ["EnvPool"]


class EnvPool:
    """Leases idle envs of `spec` (starting one when none is idle); closes them all on close().

    A copy of a pool (`copy.deepcopy`, as DSPy's optimisers make of a program) is a new, empty
    pool of the same spec and options: copies never share an env, so closing one never touches
    another's."""

    def __init__(self, spec: EnvSpec, options: dict[str, Any] | None = None):
        self.spec, self.options = spec, dict(options or {})
        self._idle: list[TextEnv] = []
        self._all: list[TextEnv] = []
        self._lock = threading.Lock()

    def __deepcopy__(self, memo: dict[int, Any]) -> EnvPool:
        return EnvPool(self.spec, self.options)

    def _factory(self) -> TextEnv:
        return self.spec.make_env(**self.options)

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
