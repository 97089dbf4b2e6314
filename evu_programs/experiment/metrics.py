"""One report row per evaluated model and decoding: outcome, format, cost, the belief's precision
and recall against the true observed state (beside the trivial baselines' on the same steps) and
the shared probe's belief value (`probing.shared`), each None ("n/a") where nothing was measured."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, Field

from evu_programs.results.metrics import wilson_interval

if TYPE_CHECKING:
    from evu_programs.envs.base import EnvSpec

__all__ = ["EvalRow", "eval_row", "target_stats", "ACTION_LINE"]

#: The target line whose tokens are the action's share (`Action: <action>`).
ACTION_LINE = "Action:"


class EvalRow(BaseModel):
    """What one evaluation run measured."""

    model: str = Field(description="base or sft")
    variant: str
    decoding: str = Field(description="none or actions (the action grammar)")
    seed: int | None = Field(
        default=None, description="the training seed, when the experiment trains several"
    )
    episodes: int = 0
    errors: int = 0
    successes: int = 0
    success_rate: float | None = None
    success_ci: tuple[float, float] | None = None
    outcomes: dict[str, bool] = Field(
        default_factory=dict,
        description="each finished episode's success, by episode id (the task it played), for the "
        "paired test between arms played on the same tasks",
    )
    mean_score: float | None = None
    steps: int = 0
    parse_rate: float | None = Field(default=None, description="steps whose reply parsed / steps")
    grounding: float | None = Field(default=None, description="actions the env accepted / actions")
    tokens_per_step: float | None = None
    s_per_step: float | None = Field(default=None, description="episode wall time / steps")
    belief_stated: int = Field(default=0, description="belief facts the model stated, every step counted")
    belief_precision: float | None = Field(
        default=None, description="stated facts true and perceived, each counted once per change"
    )
    belief_recall: float | None = Field(
        default=None, description="facts of the true observed state the belief states, once per change"
    )
    belief_precision_steps: float | None = Field(default=None, description="precision, every step counted")
    belief_recall_steps: float | None = Field(default=None, description="recall, every step counted")
    belief_verdict: str | None = Field(
        default=None, description="'better than every baseline' or 'no better than <baseline>' (by F1)"
    )
    belief: dict[str, Any] | None = Field(
        default=None,
        description="the model's and each baseline's counts by fact type (a BeliefComparison as JSON); "
        "None when the run states no belief",
    )
    probe_A: float | None = Field(
        default=None, description="mean true belief value on the shared cases, at the matched stage"
    )
    probe_n: int = Field(default=0, description="shared cases probed")
    probe_ci: tuple[float, float] | None = Field(default=None, description="case bootstrap 95% interval")
    probe_stage: str | None = Field(default=None, description="the matched stage: subsequent or current")
    probe_updated_A: float | None = Field(default=None, description="the same at `updated`, if any")
    probe_updated_ci: tuple[float, float] | None = None
    probe_note: str | None = None

    @property
    def label(self) -> str:
        seed = f" seed {self.seed}" if self.seed is not None else ""
        return f"{self.model} {self.variant}{seed} ({self.decoding})"


def _share(part: float, whole: float) -> float | None:
    return part / whole if whole else None


def eval_row(
    model: str, variant: str, decoding: str, run_dir: Path, env: str | EnvSpec, env_options: dict[str, Any]
) -> EvalRow:
    """The row of the evaluation run in `run_dir` (its belief facts scored by replaying it in
    `env`, a name or a spec)."""
    from evu_programs.export.grounded.check import score_run
    from evu_programs.runs.store import open_run

    records = open_run(run_dir, need_episodes=True).records()
    done = [r for r in records if r.error is None]
    steps = [s for r in done for s in r.trajectory]
    actions = [s for s in steps if s.action]
    successes = sum(r.success for r in done)
    belief = score_run(done, env, **env_options)
    total = belief.model.total
    return EvalRow(
        model=model,
        variant=variant,
        decoding=decoding,
        episodes=len(records),
        errors=len(records) - len(done),
        successes=successes,
        success_rate=_share(successes, len(done)),
        success_ci=wilson_interval(successes, len(done)) if done else None,
        outcomes={r.episode_id: r.success for r in done},
        mean_score=_share(sum(r.score for r in done), len(done)),
        steps=len(steps),
        parse_rate=_share(sum(s.parse_error is None for s in steps), len(steps)),
        grounding=_share(sum(s.valid for s in actions), len(actions)),
        tokens_per_step=_share(sum(s.prompt_tokens + s.completion_tokens for s in steps), len(steps)),
        s_per_step=_share(sum(r.wall_time_s for r in done), len(steps)),
        belief_stated=total.stated_steps,
        belief_precision=total.precision,
        belief_recall=total.recall,
        belief_precision_steps=total.precision_steps,
        belief_recall_steps=total.recall_steps,
        belief_verdict=belief.verdict,
        belief=belief.model_dump(mode="json") if belief.model.steps else None,
    )


def target_stats(data: Path, tokenizer: Any) -> dict[str, Any]:
    """What one arm trains on, read from its `messages` file: samples, the mean target (assistant
    reply) length in characters and in `tokenizer`'s tokens, and the share of all target tokens
    that the `Action:` line takes (under a per-token loss, the action's share of the gradient)."""
    chars = tokens = action = samples = 0
    with open(data, encoding="utf-8") as lines:
        for line in lines:
            if not line.strip():
                continue
            replies = [m["content"] for m in json.loads(line)["messages"] if m["role"] == "assistant"]
            for reply in replies:
                samples += 1
                chars += len(reply)
                tokens += len(tokenizer(reply, add_special_tokens=False)["input_ids"])
                acted = [t for t in reply.splitlines() if t.startswith(ACTION_LINE)]
                action += sum(len(tokenizer(t, add_special_tokens=False)["input_ids"]) for t in acted)
    return {
        "targets": samples,
        "target_chars": round(chars / samples, 1) if samples else None,
        "target_tokens": round(tokens / samples, 1) if samples else None,
        "action_token_share": round(action / tokens, 4) if tokens else None,
    }
