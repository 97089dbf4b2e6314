"""Shared bits of the performance benchmarks: paths, the mock LM, timing and printing."""

from __future__ import annotations

import os
import statistics
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:  # `benchmarks.*` and `evu_programs` from a checkout
    sys.path.insert(0, str(ROOT))

from evu_programs.envs.base import EnvSpec  # noqa: E402

if TYPE_CHECKING:  # DSPy is imported by what uses it: a benchmark may start engines first
    import dspy

__all__ = ["ROOT", "mock_lm", "stopwatch", "median", "slope", "print_table", "sw_available", "EnvTimer",
           "TimedSpec", "fresh_envs", "prestart", "engine_starts", "load_note", "fluid_makespan"]  # fmt: skip


def mock_lm(api_base: str, cache: bool = False, engine: str = "auto") -> dspy.BaseLM:
    """The LM `evu run --model openai/mock` would build (the project's `make_lm`), on the mock server.

    engine "auto" is DSPy 3.4's default (its own OpenAI-compatible client where it can, LiteLLM
    otherwise); "litellm" forces the LiteLLM path."""
    from evu_programs.lm.configure import make_lm

    return make_lm("openai/mock", api_base=api_base, api_key="mock", cache=cache, engine=engine,
                   num_retries=0)  # fmt: skip


@contextmanager
def stopwatch() -> Iterator[Callable[[], float]]:
    """`with stopwatch() as elapsed: ...; elapsed()` -> seconds (frozen when the block ends)."""
    start, end = time.perf_counter(), None

    def elapsed() -> float:
        return (end or time.perf_counter()) - start

    try:
        yield elapsed
    finally:
        end = time.perf_counter()


def median(values: Sequence[float]) -> float:
    return statistics.median(values) if values else float("nan")


def slope(xs: Sequence[float], ys: Sequence[float]) -> float:
    """Least-squares slope of ys over xs."""
    return statistics.linear_regression(xs, ys).slope


def print_table(title: str, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    """A plain fixed-width table (benchmark output is meant to be pasted into notes)."""
    cells = [[str(h) for h in header]] + [[f"{c:.3g}" if isinstance(c, float) else str(c) for c in r]
                                          for r in rows]  # fmt: skip
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    print(f"\n## {title}")
    for i, row in enumerate(cells):
        padded = [c.rjust(w) if j else c.ljust(w) for j, (c, w) in enumerate(zip(row, widths, strict=True))]
        print("  ".join(padded))
        if i == 0:
            print("  ".join("-" * w for w in widths))


def sw_available() -> bool:
    """ScienceWorld and a Java runtime are installed."""
    try:
        import scienceworld  # noqa: F401
    except ImportError:
        return False
    from evu_programs.envs.scienceworld.java import java_binary

    return java_binary() is not None


def fresh_envs() -> None:
    """Close the envs kept from earlier runs and any queued engine starts, so that the next run
    starts its engines cold (no-op on a tree without an env keeper)."""
    try:
        from evu_programs.program.envpool import close_kept_envs
    except ImportError:
        return
    close_kept_envs()
    if sw_available():
        from evu_programs.envs.scienceworld import engines

        engines.shutdown()


def prestart(spec: EnvSpec, n: int, tasks: Sequence[Any], **options: Any) -> None:
    """Start the run's envs in the background, as `evu.run` does at its start (no-op on a tree
    without the hook)."""
    try:
        from evu_programs.program.envpool import prestart_envs
    except ImportError:
        return
    prestart_envs(spec, n, tasks, **options)


def engine_starts() -> int | None:
    """ScienceWorld JVM starts so far in this process (None on a tree that does not count them)."""
    try:
        from evu_programs.envs.scienceworld import engines
    except ImportError:
        return None
    return engines.stats()["started"]


def fluid_makespan(ready: Sequence[float], work: float) -> float:
    """The shortest wall time in which workers that become free at `ready` (seconds) can finish
    `work` worker-seconds split with no overhead at all: the T where sum(max(0, T - r)) = work.
    A lower bound for any real schedule (episodes do not split)."""
    ready = sorted(ready)
    for k in range(len(ready), 0, -1):  # the first k workers take part, the rest come too late
        end = (sum(ready[:k]) + work) / k
        if end >= ready[k - 1]:
            return end
    return ready[0] + work


def load_note() -> str:
    """The machine's load, to print beside figures measured on shared cores."""
    one, five, _ = os.getloadavg()
    return f"load average {one:.1f} (1 min), {five:.1f} (5 min) on {os.cpu_count()} cores"


class EnvTimer:
    """Seconds spent in env calls, summed over every env a `TimedSpec` made (thread-safe)."""

    KINDS = ("start", "reset", "step", "valid_actions")

    def __init__(self) -> None:
        self.seconds = dict.fromkeys(self.KINDS, 0.0)
        self.counts = dict.fromkeys(self.KINDS, 0)
        self.samples: dict[str, list[float]] = {k: [] for k in self.KINDS}
        #: when each worker thread's first reset returned (`time.perf_counter()`): its first observation
        self.first_observation: dict[str, float] = {}
        self._lock = threading.Lock()

    def add(self, kind: str, seconds: float) -> None:
        with self._lock:
            self.seconds[kind] += seconds
            self.counts[kind] += 1
            self.samples[kind].append(seconds)

    def timed(self, kind: str, fn: Callable[..., Any], *args: Any) -> Any:
        start = time.perf_counter()
        try:
            return fn(*args)
        finally:
            end = time.perf_counter()
            self.add(kind, end - start)
            if kind == "reset":
                with self._lock:
                    self.first_observation.setdefault(threading.current_thread().name, end)

    @property
    def total(self) -> float:
        return sum(self.seconds.values())


_ACTIVE: list[EnvTimer] = []  # the timer of the newest TimedSpec: kept envs report to it


class _TimedEnv:
    def __init__(self, env: Any, timer: EnvTimer):
        self._env = env

    @property
    def _timer(self) -> EnvTimer:
        return _ACTIVE[-1]

    def reset(self, task: Any) -> Any:
        return self._timer.timed("reset", self._env.reset, task)

    def step(self, action: str) -> Any:
        return self._timer.timed("step", self._env.step, action)

    def valid_actions(self) -> list[str]:
        return self._timer.timed("valid_actions", self._env.valid_actions)

    def expert_actions(self, task: Any) -> list[str]:
        return self._env.expert_actions(task)

    def close(self) -> None:
        self._env.close()


class TimedSpec(EnvSpec):
    """An env spec that wraps another and times every env start, reset, step and action listing,
    so a benchmark can take the env's own time out of a run's wall time."""

    def __init__(self, inner: EnvSpec, timer: EnvTimer):
        self.inner, self.timer = inner, timer
        _ACTIVE.append(timer)
        self.name, self.description, self.splits = inner.name, inner.description, inner.splits
        self.lists_valid_actions = inner.lists_valid_actions

    def make_env(self, **options: Any) -> Any:
        start = time.perf_counter()
        env = self.inner.make_env(**options)
        self.timer.add("start", time.perf_counter() - start)
        return _TimedEnv(env, self.timer)

    def tasks(self, split: str, split_file: Path | None = None) -> list:
        return self.inner.tasks(split, split_file)

    def prestart(self, n: int, tasks: Sequence[Any] = (), **options: Any) -> None:
        if hasattr(self.inner, "prestart"):  # older trees' specs have no prestart
            self.inner.prestart(n, tasks, **options)

    def env_key(self, **options: Any) -> Any:
        # timed envs are kept across TimedSpecs (they report to the newest one's timer), apart
        # from the untimed envs of the inner spec
        return ("timed", self.inner.env_key(**options) if hasattr(self.inner, "env_key") else self.inner.name)

    def transition_key(self, **options: Any) -> str | None:
        # timed envs play the inner env's dynamics: they share its stored transitions
        return self.inner.transition_key(**options) if hasattr(self.inner, "transition_key") else None

    def action_templates(self) -> list:
        return self.inner.action_templates()

    def template_context(self) -> dict[str, Any]:
        return self.inner.template_context()
