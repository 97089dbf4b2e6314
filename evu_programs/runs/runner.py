"""`run()`: a variant (or a built program) on a split, episodes in parallel threads, into a
resumable run directory."""

from __future__ import annotations

import datetime
import hashlib
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from importlib import metadata
from pathlib import Path
from typing import Any

import dspy
from pydantic import BaseModel, ConfigDict

from evu_programs.envs.base import EnvSpec, Task
from evu_programs.envs.registry import get_spec
from evu_programs.envs.registry import tasks as load_tasks
from evu_programs.errors import EvuError, MissingDataError, UnknownNameError
from evu_programs.lm.backends import check_backend, is_local
from evu_programs.lm.configure import check_model, describe_lm, make_lm
from evu_programs.lm.local import warm_prompt_cache
from evu_programs.program.agent import EvuProgram
from evu_programs.program.build import build
from evu_programs.program.config import ProgramConfig, validated
from evu_programs.program.envcache import configure_caches
from evu_programs.program.envpool import prestart_envs
from evu_programs.program.progress import StepListener
from evu_programs.program.state import check_file
from evu_programs.program.variants import Variant, get_variant
from evu_programs.records import EpisodeRecord
from evu_programs.runs.config import RunConfig, RunManifest
from evu_programs.runs.dispatch import dispatch_order, remember
from evu_programs.runs.executors import thread_episodes
from evu_programs.runs.progress import ProgressDisplay
from evu_programs.runs.store import RunStore, load_manifest

__all__ = ["run", "RunResult"]

_CORE_PACKAGES = ("evu-programs", "dspy", "litellm", "pydantic", "xllamacpp")


class RunResult(BaseModel):
    """What `run()` returns: the manifest, every finished record, and where they are."""

    model_config = ConfigDict(arbitrary_types_allowed=True)

    out: Path
    manifest: RunManifest
    records: list[EpisodeRecord]

    @property
    def errors(self) -> int:
        return sum(r.error is not None for r in self.records)


def _versions(spec: EnvSpec) -> dict[str, str]:
    found = {}
    for name in (*_CORE_PACKAGES, *spec.versioned_packages):
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return found


def _git_revision() -> str | None:
    try:
        root = Path(__file__).resolve().parents[2]
        done = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
        return done.stdout.strip() or None if done.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def _file_hash(path: str) -> str:
    file = Path(path)
    if not file.is_file():
        raise MissingDataError(f"program file not found: {file}")
    return hashlib.sha256(file.read_bytes()).hexdigest()


def _settings(
    variant: str | Variant | None,
    env: str | EnvSpec | None,
    split: str | None,
    program: EvuProgram | None,
    config: RunConfig | None,
    model: str | dspy.BaseLM | None,
    options: dict[str, Any],
) -> tuple[dict[str, Any], dspy.BaseLM | None]:
    """The raw values of the run's `RunConfig`, from the arguments in order of precedence, and
    the LM object to play with when one was given (or configured in DSPy and no model named)."""
    values: dict[str, Any] = config.model_dump(exclude_unset=True) if config else {}
    values.update(options)
    if program is not None:
        clash = sorted(k for k in options if k in ProgramConfig.model_fields)
        if clash or variant is not None or env is not None:
            named = ", ".join(clash + [n for n, v in (("variant", variant), ("env", env)) if v is not None])
            raise EvuError(f"a built program carries its own {named}: pass them to build() instead")
        values.update(program.config.program_fields())
        values["constrain"] = program.constraint.kind  # what the program really does
    if variant is not None:
        values["variant"] = variant if isinstance(variant, str) else variant.name
    if env is not None:
        values["env"] = env if isinstance(env, str) else env.name
    if split is not None:
        values["split"] = split
    lm = None
    if isinstance(model, str):
        values["model"] = model
    elif model is not None:
        lm = model
    elif "model" not in values and dspy.settings.lm is not None:
        lm = dspy.settings.lm
    if lm is not None:
        values["model"] = describe_lm(lm)[0]
    return values, lm


def _lm_settings(cfg: RunConfig) -> dict[str, Any]:
    return {"engine": cfg.engine, "retries": cfg.retries, "timeout": cfg.timeout}


class _Phases:
    """Phase lines for slow starts only: a phase is announced when it is still running after
    `delay` seconds, so input refused in the first moments gets its one error line and nothing else.
    A cancelled phase is never printed, even when its timer had already fired: announcing and
    cancelling take one lock."""

    def __init__(self, callback: Callable[[str], None] | None, delay: float = 0.5):
        self.callback, self.delay = callback, delay
        self._lock = threading.RLock()  # reentrant: `cancel_pending` cancels each phase under it
        self._pending: list[_Phase] = []

    def begin(self, message: str) -> _Phase | None:
        if self.callback is None:
            return None
        phase = _Phase(message, self.delay, self.callback, self._lock)
        self._pending.append(phase)
        return phase

    def cancel_pending(self) -> None:
        """Drop the phases not announced yet (the run failed, or they ended quickly)."""
        with self._lock:  # all at once: no phase line starts after this
            for phase in self._pending:
                phase.cancel()
            self._pending.clear()


class _Phase:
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
        with self._lock:  # waits for an announcement in progress, and stops any later one
            self.cancelled = True
            self._timer.cancel()


def _background(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Future:
    """`fn(*args, **kwargs)` in a daemon thread (an exit never waits for it); its future."""
    future: Future = Future()

    def work() -> None:
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # handed to whoever waits on the future
            future.set_exception(exc)

    threading.Thread(target=work, daemon=True, name=f"evu-{getattr(fn, '__name__', 'task')}").start()
    return future


def _both(first: Callable[..., None], second: Callable[..., None] | None) -> Callable[..., None]:
    if second is None:
        return first
    return lambda *args: (first(*args), second(*args))


def run(
    variant: str | Variant | None = None,
    env: str | EnvSpec | None = None,
    split: str | None = None,
    *,
    out: str | Path,
    program: EvuProgram | None = None,
    config: RunConfig | None = None,
    model: str | dspy.BaseLM | None = None,
    tasks: Sequence[Task] | None = None,
    resume: bool = False,
    on_episode: Callable[[EpisodeRecord], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
    on_step: StepListener | None = None,
    on_phase: Callable[[str], None] | None = None,
    progress: bool | None = None,
    **options: Any,
) -> RunResult:
    """Run a variant (or a built `program`) on a split, writing `out/manifest.json` and
    `out/episodes.jsonl`.

    Settings come from `config` (a `RunConfig`), then `options` (any `RunConfig` field: mode,
    limit, max_steps, history, workers, retries, timeout, constrain, adapter, engine, cache_dir,
    env_options, ...), then the positional arguments. `env` may be an `EnvSpec` that is not
    registered. `model` is a LiteLLM model string, "local", a `dspy.LM`, or None for the LM
    configured in DSPy (else the embedded local model). `resume` keeps finished episodes and
    redoes errored ones, and refuses a directory whose manifest has other settings; without it
    an existing non-empty run directory is refused. `tasks` replaces the split's task list.

    Callbacks: `on_start(total, already_done)`, `on_step(StepEvent)` after every env step (from the
    worker threads), `on_episode(EpisodeRecord)` as each episode is stored, `on_phase(message)` for
    slow starts. `progress=True` shows all of them on stderr (`ProgressDisplay`), `False` keeps the
    run quiet; the default shows them when stderr is a terminal and no callback was given."""
    callbacks_given = any(c is not None for c in (on_episode, on_start, on_step, on_phase))
    if progress is None:
        progress = sys.stderr.isatty() and not callbacks_given
    if progress:
        title = variant if isinstance(variant, str) else getattr(variant or program, "name", "run")
        with ProgressDisplay(str(title or "run")) as shown:
            callbacks = {
                "on_episode": _both(shown.episode, on_episode),
                "on_start": _both(shown.start, on_start),
                "on_step": _both(shown.step, on_step),
                "on_phase": _both(shown.phase, on_phase),
            }
            return run(variant, env, split, out=out, program=program, config=config, model=model,
                       tasks=tasks, resume=resume, **callbacks, **options)  # fmt: skip
    phases = _Phases(on_phase)
    try:
        return _run(variant, env, split, out, program, config, model, tasks, resume, on_episode, on_start,
                    on_step, phases, options)  # fmt: skip
    finally:
        phases.cancel_pending()


def _run(variant, env, split, out, program, config, model, tasks, resume, on_episode, on_start, on_step,  # noqa: ANN001
         phases: _Phases, options: dict[str, Any]) -> RunResult:  # fmt: skip
    """`run()` once the callbacks are set up."""
    values, lm = _settings(variant, env, split, program, config, model, options)
    given_lm = lm is not None
    if program is not None:
        spec, chosen = program.spec, program.variant
    else:
        spec = env if isinstance(env, EnvSpec) else get_spec(values.get("env", "scienceworld"))
        chosen = variant if isinstance(variant, Variant) else get_variant(values.get("variant", "react+evu"))
    if values.get("program"):
        values["program_hash"] = _file_hash(values["program"])
    cfg: RunConfig = validated(RunConfig, **values).resolved()
    cfg.check()
    spec.check()  # e.g. Java for ScienceWorld: one line now, not an error per episode
    env_facts = spec.manifest_facts(**cfg.env_options)  # also refuses bad env options, before any start
    if cfg.backend == "ray":
        from evu_programs.runs import ray_backend

        ray_backend.check_address(cfg.ray_address)
    if cfg.program and program is None:  # a foreign program file is refused before anything starts
        check_file(cfg.program, variant=cfg.variant, env=spec.name, mode=cfg.mode, adapter=cfg.adapter)
    if cfg.constraint_kind != "none":  # bad input, caught before any server starts
        check_backend(describe_lm(lm)[0] if lm is not None else cfg.model)
    if lm is None:
        check_model(cfg.model)
    if tasks is None and cfg.split_file and not Path(cfg.split_file).is_file():
        raise MissingDataError(f"split file not found: {cfg.split_file}")

    if tasks is None and cfg.split_file is None and cfg.split not in spec.splits:  # before any start
        raise UnknownNameError(f"{spec.name} split", cfg.split, spec.splits)
    store = RunStore(Path(out))
    finished: list[EpisodeRecord] = []
    if store.existing():
        if not resume:
            raise EvuError(
                f"{store.episodes_path} already holds episodes: pass --resume or choose a new --out"
            )
        before = load_manifest(store.out)
        if before is not None:
            differ = before.config().differences(cfg)
            if differ:
                raise EvuError(
                    f"cannot resume {store.out}: settings differ from its manifest: {', '.join(differ)}"
                )
        finished = [r for r in store.existing() if r.error is None]
        store.keep_only(finished)  # drops errored episodes and any torn line
    configure_caches(cfg.cache_dir, cfg.env_cache)
    # The tasks load (tens of ms) before the embedded model starts: a malformed split file or missing
    # data is refused before any server starts, and no weights load competes with that check.
    tasks_phase = (
        phases.begin(f"loading {spec.name} tasks ({cfg.split_file or cfg.split})...")
        if tasks is None
        else None
    )
    chosen_tasks = list(tasks) if tasks is not None else load_tasks(spec, cfg.split, cfg.split_file)
    if tasks_phase:
        tasks_phase.cancel()  # announced only when it was slow
    chosen_tasks = chosen_tasks[: cfg.limit] if cfg.limit is not None else chosen_tasks
    if not chosen_tasks:
        raise EvuError(f"no tasks in {spec.name} split {cfg.split!r}")
    starting = None
    if lm is None and is_local(cfg.model):  # the weights load while the envs start and the program builds
        phases.begin(f"starting the embedded model {cfg.model} (weights load and server start)...")
        starting = _background(make_lm, cfg.model, **_lm_settings(cfg))
    done_ids = {r.episode_id for r in finished}
    todo = dispatch_order(spec, [t for t in chosen_tasks if t.id not in done_ids], cfg.workers)
    if cfg.backend == "threads" and todo:  # slow env starts (JVMs) overlap the LM setup below
        prestart_envs(spec, min(cfg.workers, len(todo)), todo, **cfg.env_options)
    cluster = None
    if cfg.backend == "ray":  # in this thread: Ray ties its processes to the thread that starts them
        phases.begin(f"connecting to Ray ({cfg.ray_address or 'a new local cluster'})...")
        cluster = ray_backend.join(cfg.ray_address, cfg.workers, len(todo))  # actors start meanwhile
    if lm is None:
        lm = starting.result() if starting else make_lm(cfg.model, **_lm_settings(cfg))
    owned = program is None
    if program is None:
        knobs = {k: v for k, v in cfg.program_fields().items() if k not in ("variant", "env", "mode")}
        program = build(chosen, spec, cfg.mode, lm=lm, **knobs)
        if cfg.program:
            program.load(cfg.program)
    served, lm_kwargs = describe_lm(lm)
    if is_local(served) and todo:  # the fixed prefix reaches the prompt cache while envs start
        phases.begin("warming the embedded model's prompt cache with the instructions...")
        _background(warm_prompt_cache, lm, program.first_system_message())
    manifest = RunManifest(
        **cfg.model_dump(),
        created=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        served_model=served,
        lm_kwargs=lm_kwargs,
        generated_data=any(t.generated for t in chosen_tasks),
        env_facts=env_facts,
        versions=_versions(spec),
        git_revision=_git_revision(),
        n_tasks=len(chosen_tasks),
    )
    if cluster is not None:
        manifest = manifest.model_copy(update={"cluster": cluster})
        settings = {"cache_dir": cfg.cache_dir, "env_cache": cfg.env_cache, **_lm_settings(cfg)}
        ship = given_lm or is_local(cfg.model)
        played = ray_backend.ray_episodes(program, todo, lm, model=cfg.model, workers=cfg.workers,
                                          ship_lm=ship, lm_settings=settings)  # fmt: skip
    else:
        played = thread_episodes(program, todo, lm, cfg.model, cfg.workers, on_step)
    store.write_manifest(manifest)
    if on_start:
        on_start(len(chosen_tasks), len(finished))
    records = list(finished)
    try:
        for record in played:
            store.append(record)
            records.append(record)
            remember(record)
            if on_episode:
                on_episode(record)
    finally:
        if owned:  # a program the caller built stays theirs to close
            program.close()
    order = {t.id: i for i, t in enumerate(chosen_tasks)}
    records.sort(key=lambda r: order.get(r.episode_id, len(order)))
    return RunResult(out=store.out, manifest=manifest, records=records)
