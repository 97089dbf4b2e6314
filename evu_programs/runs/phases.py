"""What a person sees of a slow start, and the starts that run in the background.

`Phases` prints a phase line ("starting the embedded model ...") only for a phase still running
after `delay` seconds, so input refused in the first moments gets its one error line and nothing
else; a cancelled phase line never prints, even when its timer had fired (announcing and
cancelling take one lock). `background()` runs a start in a daemon thread. `start_lm()` begins
the run's LM: the embedded model's weights load in the background while the envs and the program
start. `start_envs_early()` and `start_model_early()` are the starts `evu run` makes before the
runner's imports (DSPy: a few seconds): the backend's own early start (`Executor.start_early`)
of the run's slow envs, and the embedded model's server process.

This module imports nothing heavy: the CLI uses it before DSPy is loaded."""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import Future
from typing import TYPE_CHECKING, Any

from evu_programs.lm.ref import ModelRef  # light: no LM library is imported

if TYPE_CHECKING:
    import dspy

    from evu_programs.runs.config import RunConfig

__all__ = ["Phases", "Phase", "background", "start_lm", "start_envs_early", "start_model_early"]


class Phases:
    """Phase lines for slow starts only: `begin(message)` announces `message` through `callback`
    when the phase is still running after `delay` seconds; `cancel_pending()` drops every phase
    not announced yet, and no phase line starts after it returns."""

    def __init__(self, callback: Callable[[str], None] | None, delay: float = 0.5):
        self.callback, self.delay = callback, delay
        self._lock = threading.RLock()  # reentrant: `cancel_pending` cancels each phase under it
        self._pending: list[Phase] = []

    def begin(self, message: str) -> Phase | None:
        """Start timing a phase; None when nobody listens. Cancel it when it ends."""
        if self.callback is None:
            return None
        phase = Phase(message, self.delay, self.callback, self._lock)
        self._pending.append(phase)
        return phase

    def cancel_pending(self) -> None:
        """Drop the phases not announced yet (the run failed, or they ended quickly)."""
        with self._lock:  # all at once: no phase line starts after this
            for phase in self._pending:
                phase.cancel()
            self._pending.clear()


class Phase:
    """One phase, announced by `callback` if still running after `delay` seconds; `cancel()`
    when it ended."""

    def __init__(self, message: str, delay: float, callback: Callable[[str], None], lock: threading.RLock):
        self.message, self._callback, self._lock = message, callback, lock
        self.cancelled = False
        self._timer = threading.Timer(delay, self._announce)
        self._timer.daemon = True
        self._timer.start()

    def _announce(self) -> None:
        with self._lock:
            if not self.cancelled:
                self._callback(self.message)

    def cancel(self) -> None:
        """End the phase: its line never prints from now on (waits for one being printed)."""
        with self._lock:  # waits for an announcement in progress, and stops any later one
            self.cancelled = True
            self._timer.cancel()


def background(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Future:
    """`fn(*args, **kwargs)` in a daemon thread (an exit never waits for it); its future."""
    future: Future = Future()

    def work() -> None:
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # handed to whoever waits on the future
            future.set_exception(exc)

    threading.Thread(target=work, daemon=True, name=f"evu-{getattr(fn, '__name__', 'task')}").start()
    return future


def lm_settings(cfg: RunConfig) -> dict[str, Any]:
    """The `make_lm` settings of a run (also shipped to Ray actors that make their own LM).

    Under the default engine, a run that sends no grammar to an `openai/...` model behind a base
    URL in the environment (`OPENAI_API_BASE`: vLLM, llama.cpp, a proxy) takes DSPy's own client:
    DSPy alone would route it through LiteLLM, whose import (~5 s of CPU) then sits before the
    first reply. A grammar travels in `extra_body`, which only LiteLLM sends, so a constrained
    run keeps LiteLLM."""
    from evu_programs.lm.configure import env_base_url

    engine = cfg.engine
    openai = ModelRef.parse(cfg.model).provider == "openai"  # `openai/...`, the served local names included
    if engine in (None, "auto") and cfg.constrain == "none" and openai:
        engine = "lm15" if env_base_url(cfg.model) else engine
    return {"engine": engine, "retries": cfg.retries, "timeout": cfg.timeout}


def start_lm(cfg: RunConfig, phases: Phases) -> Callable[[], dspy.BaseLM]:
    """Begin making the run's LM; call the result to get it. The embedded model's weights load
    (and its server starts) in the background from now, with a phase line when slow; any other
    model is made when asked for (a `dspy.LM` is quick to make)."""
    from evu_programs.lm import configure

    if not ModelRef.parse(cfg.model).is_local:
        return lambda: configure.make_lm(cfg.model, **lm_settings(cfg))
    phases.begin(f"starting the embedded model {cfg.model} (weights load and server start)...")
    return background(configure.make_lm, cfg.model, **lm_settings(cfg)).result


def start_envs_early(cfg: RunConfig) -> None:
    """Start the run's slow envs (ScienceWorld JVMs) now, while the runner's imports load: the
    backend's own early start (`Executor.start_early`; the threads backend's envs load their first
    tasks as well). Input the runner refuses is left to it, which says so in one line."""
    from evu_programs.errors import EvuError
    from evu_programs.runs.executors import get_executor

    try:
        executor = get_executor(cfg.backend)
    except EvuError:
        return
    executor.start_early(cfg)


def start_model_early(cfg: RunConfig) -> None:
    """Spawn the embedded model's server process now (`lm.server_process.spawn_early`), so its
    weights load on another core while the runner's imports load; the run's LM takes it over.
    Nothing happens for any other model, or for input the runner will refuse in one line."""
    ref = ModelRef.parse(cfg.model)
    if not ref.is_local:
        return
    from evu_programs.errors import EvuError
    from evu_programs.lm import server_process
    from evu_programs.lm.local_models import gguf_model, resolve_local

    if ref.kind == "gguf" and ref.path_text is None:
        return  # refused by the LM factory: the served string alone does not say where the file is
    try:
        model = resolve_local(ref.local_key) if ref.kind == "local" else gguf_model(str(ref.path_text))
        server_process.spawn_early(server_process.spec_for(model))
    except (EvuError, OSError):
        return
