"""`annotate()`: expert trajectories whose other fields (belief, thought, plan, ...) the LM writes.

Each task is played on its expert path (`TextEnv.expert_actions`: ScienceWorld's gold path,
ALFWorld's planner, VirtualHome's gold program) by an `AnnotatingProgram`, through the runner,
into an ordinary run directory that exports like any other. Episodes where the expert path does
not reach success (or that end in an error) are dropped from `episodes.jsonl` and counted, with
their ids, in `annotation.json` beside it."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import dspy
from pydantic import BaseModel

from evu_programs.envs.base import EnvSpec, Task
from evu_programs.envs.registry import get_spec
from evu_programs.lm.configure import is_local, make_lm
from evu_programs.program.annotate import AnnotatingProgram
from evu_programs.program.variants import Variant, get_variant
from evu_programs.records import EpisodeRecord
from evu_programs.runs.runner import run
from evu_programs.runs.store import RunStore

__all__ = ["annotate", "AnnotationResult", "ANNOTATION_FILE", "DROPPED"]

ANNOTATION_FILE = "annotation.json"
DROPPED = {
    "expert_failed": "the expert path did not reach success",
    "error": "the episode ended in an error",
}


class AnnotationResult(BaseModel):
    """The kept episodes, the dropped ones by reason, and where the run directory is."""

    out: Path
    kept: list[EpisodeRecord]
    dropped: dict[str, list[str]]
    steps_missing_fields: int = 0

    @property
    def summary(self) -> dict[str, Any]:
        """What `annotation.json` holds."""
        return {
            "source": "expert actions (TextEnv.expert_actions), other fields written by the LM",
            "kept": len(self.kept),
            "dropped": {DROPPED[k]: len(v) for k, v in self.dropped.items()},
            "dropped_episodes": self.dropped,
            "steps_missing_fields": self.steps_missing_fields,
        }


def _drop_reason(record: EpisodeRecord) -> str | None:
    if record.error is not None:
        return "error"
    return None if record.success else "expert_failed"


def annotate(
    variant: str | Variant = "react+evu",
    env: str | EnvSpec = "scienceworld",
    split: str = "train",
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
    constrain: str | None = None,
    engine: str | None = None,
    env_options: dict[str, Any] | None = None,
    on_episode: Callable[[EpisodeRecord], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
) -> AnnotationResult:
    """Play every task of `split` on its expert path with `variant`, the LM writing only the
    variant's other fields given the chosen action; write the run directory `out`.

    An expert path plays to its end whatever the task's step limit (`max_steps` caps it). The
    arguments are `evu.run`'s; `constrain` defaults to "actions" for the embedded model (the
    annotation calls then use the `format` grammar of their own fields)."""
    spec = env if isinstance(env, EnvSpec) else get_spec(env)
    chosen = variant if isinstance(variant, Variant) else get_variant(variant)
    if model is None and dspy.settings.lm is not None:
        model = dspy.settings.lm
    local = model is None or (isinstance(model, str) and is_local(model))
    lm = model if isinstance(model, dspy.BaseLM) else make_lm(model or "local", engine=engine)
    program = AnnotatingProgram(
        chosen,
        spec,
        mode=mode,
        history=history,
        max_steps=max_steps,
        constrain=constrain or ("actions" if local else "none"),
        env_options=env_options,
    )
    try:
        result = run(
            chosen,
            spec,
            split,
            out=out,
            model=lm,
            mode=mode,
            split_file=split_file,
            tasks=tasks,
            limit=limit,
            max_steps=max_steps,
            history=history,
            workers=workers,
            resume=resume,
            cache_dir=cache_dir,
            constrain=program.constrain,
            engine=engine,
            env_options=env_options,
            on_episode=on_episode,
            on_start=on_start,
            program=program,
        )
    finally:
        program.close()
    dropped: dict[str, list[str]] = {}
    kept = []
    for record in result.records:
        reason = _drop_reason(record)
        if reason:
            dropped.setdefault(reason, []).append(record.episode_id)
        else:
            kept.append(record)
    store = RunStore(result.out)
    store.keep_only(kept)
    outcome = AnnotationResult(
        out=result.out,
        kept=kept,
        dropped=dropped,
        steps_missing_fields=sum(bool(s.parse_error) for r in kept for s in r.trajectory),
    )
    tmp = result.out / (ANNOTATION_FILE + ".tmp")
    tmp.write_text(json.dumps(outcome.summary, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, result.out / ANNOTATION_FILE)
    return outcome
