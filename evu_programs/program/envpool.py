"""A pool of env instances so one program can play episodes in several threads at once."""

from __future__ import annotations

import threading
import weakref
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from evu_programs.envs.base import EnvSpec, TextEnv

__all__ = ["EnvPool"]


class EnvPool:
    """Leases idle envs of `spec` (starting one when none is idle); closes them all on close().

    A copy of a pool (`copy.deepcopy`, as DSPy's optimisers make of a program, or a pickled and
    loaded one) is a new, empty pool of the same spec and options: copies never share an env, so
    closing or collecting one never touches another's. A pool closes its own envs when it is
    garbage-collected (or at exit)."""

    def __init__(self, spec: EnvSpec, options: dict[str, Any] | None = None):
        self.spec, self.options = spec, dict(options or {})
        self._idle: list[TextEnv] = []
        self._all: list[TextEnv] = []
        self._lock = threading.Lock()
        weakref.finalize(self, _close_all, self._all)  # holds the list, never the pool

    def __deepcopy__(self, memo: dict[int, Any]) -> EnvPool:
        return EnvPool(self.spec, self.options)

    def __getstate__(self) -> dict[str, Any]:
        return {"spec": self.spec, "options": self.options}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["spec"], state["options"])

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
        """Close every env this pool started (it stays usable: a later lease starts a new one)."""
        with self._lock:
            envs = list(self._all)
            self._all.clear()
            self._idle.clear()
        for env in envs:
            env.close()


def _close_all(envs: list[TextEnv]) -> None:
    for env in list(envs):
        env.close()
    envs.clear()
