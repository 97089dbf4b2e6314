"""`annotate()`: expert trajectories whose other fields (belief, thought, plan, ...) the LM writes,
or, with `annotator="env"`, the env's true state writes (`evu_programs.export.grounded`).

Each task is played on its expert path (`TextEnv.expert_actions`: ScienceWorld's gold path,
ALFWorld's planner or searching expert, VirtualHome's gold program) by an `AnnotatingProgram`,
through the runner, into an ordinary run directory that exports like any other. Episodes where
the expert path does not reach success (or that end in an error) are dropped from
`episodes.jsonl` and counted, with their ids, in `annotation.json` beside it, which also records
which annotator wrote the fields and what the kept paths show: the share of steps whose
`verification` says "contradicted", and on ALFWorld the share of search steps and the mean number
of receptacles reached before the first `take` (`evu_programs.envs.alfworld.expert.path_stats`).

The env annotator plays ALFWorld's searching expert unless the env options say otherwise
(`ENV_ANNOTATOR_OPTIONS`; `env_options={"expert": "planner"}` keeps the planner's path)."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import dspy
from pydantic import BaseModel, Field

from evu_programs.envs.base import EnvSpec, Task
from evu_programs.envs.registry import get_spec
from evu_programs.envs.scienceworld.expert import DEFAULT_FAILURE_RATE as SW_FAILURE_RATE
from evu_programs.errors import EvuError
from evu_programs.export.annotate_config import ANNOTATORS, AnnotateConfig, annotate_config
from evu_programs.export.grounded import ENV_ANNOTATOR, NoLM, env_facts
from evu_programs.export.grounded.filler import TokenCount, with_filler
from evu_programs.fileio import write_atomic
from evu_programs.lm.configure import describe_lm
from evu_programs.program.annotate import AnnotatingProgram
from evu_programs.program.build import build
from evu_programs.program.config import ProgramConfig, validated
from evu_programs.program.variants import Variant, get_variant
from evu_programs.records import EpisodeRecord
from evu_programs.runs.config import RunConfig
from evu_programs.runs.runner import run
from evu_programs.runs.store import RunStore

__all__ = [
    "annotate",
    "annotate_config",
    "AnnotateConfig",
    "AnnotationResult",
    "ANNOTATION_FILE",
    "DROPPED",
    "ANNOTATORS",
    "ENV_ANNOTATOR_OPTIONS",
    "path_measures",
]

ANNOTATION_FILE = "annotation.json"
DROPPED = {
    "expert_failed": "the expert path did not reach success",
    "error": "the episode ended in an error",
}
#: Env options the env annotator plays under unless the caller sets them, per env: on ALFWorld
#: the searching expert, which needs a belief (the planner knows where everything is); on
#: ScienceWorld the gold path with refused mistakes (`envs.scienceworld.expert`).
ENV_ANNOTATOR_OPTIONS: dict[str, dict[str, Any]] = {
    "alfworld": {"expert": "search"},
    "scienceworld": {"expert_failure_rate": SW_FAILURE_RATE},  # gold, with refused mistakes
}
_SHARE_DIGITS = 4


def path_measures(records: Sequence[EpisodeRecord], env: str) -> dict[str, float | None]:
    """What the played paths show: `contradicted_share` (steps whose `verification` starts with
    "contradicted", of the steps that have one; None without any), and on ALFWorld
    `search_steps_share` (of all steps) and `mean_receptacles_before_first_take` (over episodes
    with a `take`); None for other envs."""
    steps = [s for r in records for s in r.trajectory]
    verified = [s.fields["verification"] for s in steps if s.fields.get("verification")]
    contradicted = sum(v.strip().lower().startswith("contradicted") for v in verified)
    out: dict[str, float | None] = {
        "contradicted_share": round(contradicted / len(verified), _SHARE_DIGITS) if verified else None,
        "search_steps_share": None,
        "mean_receptacles_before_first_take": None,
    }
    if env == "alfworld" and steps:
        from evu_programs.envs.alfworld.expert import path_stats

        stats = [
            path_stats([s.action for s in r.trajectory], [s.valid for s in r.trajectory]) for r in records
        ]
        out["search_steps_share"] = round(sum(p.search_steps for p in stats) / len(steps), _SHARE_DIGITS)
        before = [
            p.receptacles_before_first_take for p in stats if p.receptacles_before_first_take is not None
        ]
        out["mean_receptacles_before_first_take"] = (
            round(sum(before) / len(before), _SHARE_DIGITS) if before else None
        )
    return out


class AnnotationResult(BaseModel):
    """The kept episodes, the dropped ones by reason, and where the run directory is."""

    out: Path
    kept: list[EpisodeRecord]
    dropped: dict[str, list[str]]
    steps_missing_fields: int = 0
    annotator: str = "lm"
    measures: dict[str, float | None] = Field(
        default_factory=dict, description="`path_measures` of the kept episodes"
    )

    @property
    def summary(self) -> dict[str, Any]:
        """What `annotation.json` holds."""
        return {
            "annotator": self.annotator,
            "source": ANNOTATORS[self.annotator],
            "kept": len(self.kept),
            "dropped": {DROPPED[k]: len(v) for k, v in self.dropped.items()},
            "dropped_episodes": self.dropped,
            "steps_missing_fields": self.steps_missing_fields,
            **self.measures,
        }


def _drop_reason(record: EpisodeRecord) -> str | None:
    if record.error is not None:
        return "error"
    return None if record.success else "expert_failed"


def _env_writer(cfg: AnnotateConfig, spec: EnvSpec, model: Any) -> tuple[AnnotateConfig, Any, Any]:
    """With the env annotator: the config it plays under (no env cache, the env's own expert
    options under the caller's), the writer and the stand-in LM; else all as given."""
    if cfg.annotator != "env":
        return cfg, None, model
    if model is not None or cfg.model is not None:
        raise EvuError("the env annotator asks no LM: leave out the model")
    env_facts(spec)  # an env without grounded facts is refused before anything starts
    options = {**ENV_ANNOTATOR_OPTIONS.get(spec.name, {}), **cfg.env_options}
    cfg = cfg.model_copy(update={"env_cache": False, "env_options": options})
    measure = TokenCount(cfg.filler_tokenizer) if cfg.filler_tokenizer else len
    return cfg, with_filler(ENV_ANNOTATOR, measure), NoLM(ENV_ANNOTATOR.name)  # + react+filler's field


def _annotating_program(cfg: AnnotateConfig, spec: EnvSpec, chosen: Variant, model: Any,
                        writer: Any) -> AnnotatingProgram:  # fmt: skip
    """The variant built as `evu run` builds it, turned into one that plays the expert path."""
    lm = model if isinstance(model, dspy.BaseLM) else None
    if model is None and dspy.settings.lm is not None:
        lm = dspy.settings.lm
    served = describe_lm(lm)[0] if lm is not None else (model or "local")
    settings = cfg.model_dump(include=set(RunConfig.model_fields) - {"model"})
    run_cfg = validated(RunConfig, **{**settings, "variant": chosen.name, "env": spec.name, "model": served})
    run_cfg = run_cfg.resolved()  # the constraint's default depends on the model, as in `evu run`
    knobs = {k: v for k, v in run_cfg.program_fields().items() if k not in ("variant", "env", "mode")}
    base = build(chosen, spec, run_cfg.mode, lm=lm if lm is not None else run_cfg.model, **knobs)
    program = AnnotatingProgram.of(base, writer=writer)
    base.close()
    return program


def _outcome(result: Any, annotator: str, env: str) -> AnnotationResult:
    """The kept episodes (only those stay in `episodes.jsonl`) and the dropped ones by reason,
    recorded in `annotation.json`."""
    dropped: dict[str, list[str]] = {}
    kept = []
    for record in result.records:
        reason = _drop_reason(record)
        if reason:
            dropped.setdefault(reason, []).append(record.episode_id)
        else:
            kept.append(record)
    RunStore(result.out).keep_only(kept)
    outcome = AnnotationResult(
        out=result.out,
        kept=kept,
        dropped=dropped,
        steps_missing_fields=sum(bool(s.parse_error) for r in kept for s in r.trajectory),
        annotator=annotator,
        measures=path_measures(kept, env),
    )
    write_atomic(result.out / ANNOTATION_FILE, json.dumps(outcome.summary, indent=2) + "\n")
    return outcome


def annotate(
    variant: str | Variant | None = None,
    env: str | EnvSpec | None = None,
    split: str | None = None,
    *,
    out: str | Path,
    config: AnnotateConfig | None = None,
    model: str | dspy.BaseLM | None = None,
    tasks: Sequence[Task] | None = None,
    resume: bool = False,
    on_episode: Callable[[EpisodeRecord], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
    **options: Any,
) -> AnnotationResult:
    """Play every task of `split` on its expert path with `variant`, the LM writing only the
    variant's other fields given the chosen action; write the run directory `out`.

    Settings come from `config` (an `AnnotateConfig`), then `options` (any of its fields:
    `evu.run`'s mode, history, max_steps, constrain, limit, split_file, workers, cache_dir,
    engine, ..., and `annotator`), then `variant`, `env`, `split` (defaults: react+evu,
    scienceworld, train) and `model` (a model string or a `dspy.BaseLM`).

    `annotator="env"` writes those fields from the env's true state instead (ALFWorld,
    ScienceWorld, VirtualHome; see `evu_programs.export.grounded`): no LM is asked, `model` must
    be None, and the run records the model "env". Its transitions are never replayed from the
    env cache (the state is read from the live env). On ALFWorld it plays the searching expert
    (env option `expert=search`, with its default failure rate) unless `env_options` names
    another (`{"expert": "planner"}`: the planner's path).

    An expert path plays to its end, or until the task is complete, whatever the task's step
    limit (`max_steps` caps it). With a decoding constraint the annotation calls use the
    `format` grammar of their own fields."""
    named = {"variant": variant, "split": split, "model": model if isinstance(model, str) else None}
    named["env"] = env.name if isinstance(env, EnvSpec) else env
    cfg = annotate_config(config, **options, **{k: v for k, v in named.items() if v is not None})
    spec = env if isinstance(env, EnvSpec) else get_spec(cfg.env)
    chosen = variant if isinstance(variant, Variant) else get_variant(cfg.variant)
    lm = model if model is not None else cfg.model
    cfg, writer, lm = _env_writer(cfg, spec, lm)
    program = _annotating_program(cfg, spec, chosen, lm, writer)
    try:
        own = set(AnnotateConfig.model_fields) - set(RunConfig.model_fields)  # annotate's alone
        settings = cfg.model_dump(
            exclude=set(ProgramConfig.model_fields) | own | {"model", "split", "program", "program_hash"}
        )
        result = run(split=cfg.split, out=out, program=program, model=lm, tasks=tasks, resume=resume,
                     on_episode=on_episode, on_start=on_start, **settings)  # fmt: skip
    finally:
        program.close()
    return _outcome(result, cfg.annotator, spec.name)
