"""`run()`: a variant on a split, episodes in parallel threads, into a resumable run directory."""

from __future__ import annotations

import datetime
import subprocess
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from importlib import metadata
from pathlib import Path
from typing import Any

import dspy
from pydantic import BaseModel, ConfigDict

from evu_programs.envs.base import EnvSpec, Task
from evu_programs.envs.registry import get_spec
from evu_programs.envs.registry import tasks as load_tasks
from evu_programs.errors import EvuError, UnknownNameError
from evu_programs.lm.configure import configure_cache, describe_lm, is_local, make_lm
from evu_programs.program.agent import CONSTRAINTS, MODES
from evu_programs.program.build import build
from evu_programs.program.variants import Variant, get_variant
from evu_programs.records import EpisodeRecord, RunManifest
from evu_programs.runs.episode import play_episode
from evu_programs.runs.store import RunStore

__all__ = ["run", "RunResult"]

_VERSIONED = (
    "evu-programs",
    "dspy",
    "litellm",
    "pydantic",
    "scienceworld",
    "alfworld",
    "textworld",
    "virtualhome-eval",
    "xllamacpp",
)


class RunResult(BaseModel):
    """What `run()` returns: the manifest, every finished record, and where they are."""

    model_config = ConfigDict(arbitrary_types_allowed=True)

    out: Path
    manifest: RunManifest
    records: list[EpisodeRecord]

    @property
    def errors(self) -> int:
        return sum(r.error is not None for r in self.records)


def _versions() -> dict[str, str]:
    found = {}
    for name in _VERSIONED:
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


def _resolve_lm(
    model: str | dspy.BaseLM | None, constrain: str | None, engine: str | None = None
) -> tuple[dspy.BaseLM, str]:
    if isinstance(model, dspy.BaseLM):
        return model, constrain or "none"
    if model is None and dspy.settings.lm is not None:
        return dspy.settings.lm, constrain or "none"
    model = model or "local"
    # small local models write no usable field unless decoding is constrained (DESIGN §5)
    lm = make_lm(model) if is_local(model) else make_lm(model, engine=engine)
    return lm, constrain or ("actions" if is_local(model) else "none")


def run(
    variant: str | Variant,
    env: str | EnvSpec = "scienceworld",
    split: str = "unseen",
    *,
    out: str | Path,
    model: str | dspy.BaseLM | None = None,
    mode: str = "fused",
    split_file: str | Path | None = None,
    tasks: Sequence[Task] | None = None,
    limit: int | None = None,
    max_steps: int | None = None,
    history: int | None = None,
    workers: int = 1,
    resume: bool = False,
    cache_dir: str | Path | None = None,
    adapter: str = "text",
    constrain: str | None = None,
    engine: str | None = None,
    env_options: dict[str, Any] | None = None,
    on_episode: Callable[[EpisodeRecord], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
) -> RunResult:
    """Run `variant` on `split` of `env`, writing `out/manifest.json` and `out/episodes.jsonl`.

    `model` is a LiteLLM model string, "local", a `dspy.LM`, or None for the LM configured in
    DSPy (else the embedded local model). `resume` keeps finished episodes and redoes errored
    ones; without it an existing non-empty run directory is refused. `constrain` defaults to
    "actions" for the embedded model and "none" otherwise; `engine="litellm"` forces LiteLLM as
    the transport for a model string."""
    if workers < 1:
        raise EvuError("workers must be at least 1")
    spec = env if isinstance(env, EnvSpec) else get_spec(env)
    variant = variant if isinstance(variant, Variant) else get_variant(variant)  # fail fast on a bad name
    if mode not in MODES:
        raise UnknownNameError("mode", mode, MODES)
    if constrain is not None and constrain not in CONSTRAINTS:
        raise UnknownNameError("constraint", constrain, CONSTRAINTS)
    chosen = list(tasks) if tasks is not None else load_tasks(spec.name, split, split_file, limit)
    if tasks is not None and limit is not None:
        chosen = chosen[:limit]
    if not chosen:
        raise EvuError(f"no tasks in {spec.name} split {split!r}")
    store = RunStore(Path(out))
    finished: list[EpisodeRecord] = []
    if store.existing():
        if not resume:
            raise EvuError(
                f"{store.episodes_path} already holds episodes: pass --resume or choose a new --out"
            )
        finished = [r for r in store.existing() if r.error is None]
        store.keep_only(finished)  # drops errored episodes and any torn line
    done_ids = {r.episode_id for r in finished}
    todo = [t for t in chosen if t.id not in done_ids]

    configure_cache(cache_dir)
    lm, constraint = _resolve_lm(model, constrain, engine)
    program = build(
        variant,
        env=spec,
        mode=mode,
        history=history,
        max_steps=max_steps,
        adapter=adapter,
        constrain=constraint,
        env_options=env_options,
    )
    model_name, lm_kwargs = describe_lm(lm)
    if constraint != "none":  # a backend that takes no grammar is bad input, caught before any episode
        from evu_programs.prompting.grammar import constraint_kwargs

        constraint_kwargs(model_name, 'root ::= "x"')
    manifest = RunManifest(
        created=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        env=spec.name,
        variant=program.variant.name,
        mode=mode,
        split=split,
        split_file=str(split_file) if split_file else None,
        limit=limit,
        max_steps=max_steps,
        history=history,
        model=model_name,
        lm_kwargs=lm_kwargs,
        adapter=adapter,
        constrain=constraint,
        cache_dir=str(cache_dir) if cache_dir else None,
        generated_data=any(t.generated for t in chosen),
        env_options=dict(env_options or {}),
        env_facts=spec.manifest_facts(**(env_options or {})),
        versions=_versions(),
        git_revision=_git_revision(),
        n_tasks=len(chosen),
    )
    store.write_manifest(manifest)
    if on_start:
        on_start(len(chosen), len(finished))
    records = list(finished)
    try:
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="episode") as pool:
            futures = [pool.submit(play_episode, program, task, lm, model_name) for task in todo]
            for future in as_completed(futures):
                record = future.result()
                store.append(record)
                records.append(record)
                if on_episode:
                    on_episode(record)
    finally:
        program.close()
    order = {t.id: i for i, t in enumerate(chosen)}
    records.sort(key=lambda r: order.get(r.episode_id, len(order)))
    return RunResult(out=store.out, manifest=manifest, records=records)
