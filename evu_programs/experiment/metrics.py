"""One report row per evaluated model and decoding: outcome, format, cost, the belief's precision
and recall against the true observed state (beside the trivial baselines' on the same steps) and
the probe's belief value, each None ("n/a") where nothing was measured."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, Field

from evu_programs.results.metrics import wilson_interval

if TYPE_CHECKING:
    from evu_programs.envs.base import EnvSpec

__all__ = ["EvalRow", "eval_row", "probe_value"]


class EvalRow(BaseModel):
    """What one evaluation run measured."""

    model: str = Field(description="base or sft")
    variant: str
    decoding: str = Field(description="none or actions (the action grammar)")
    episodes: int = 0
    errors: int = 0
    successes: int = 0
    success_rate: float | None = None
    success_ci: tuple[float, float] | None = None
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
    probe_A: float | None = Field(default=None, description="mean true belief value on neglect cases")
    probe_n: int = 0
    probe_note: str | None = None

    @property
    def label(self) -> str:
        return f"{self.model} {self.variant} ({self.decoding})"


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


def probe_value(run_dir: str | Path, model: str, out: Path, max_cases: int | None) -> dict[str, Any]:
    """The mean true belief value A of the probe's last stage over the run's neglect cases, or a
    note saying why there is none (no case found, a model without log-probabilities)."""
    from evu_programs.errors import EvuError
    from evu_programs.lm.configure import make_lm
    from evu_programs.probing.run import probe_runs
    from evu_programs.probing.stages import STAGE_ORDER

    try:
        lm = make_lm(model, max_tokens=256)
        report = probe_runs([run_dir], lm, out=out / "probe", cases="neglect", max_cases=max_cases)
    except EvuError as exc:
        return {"probe_A": None, "probe_n": 0, "note": str(exc)}
    if not report.rows:
        return {"probe_A": None, "probe_n": 0, "note": "no neglect case in the run"}
    last = max((r.stage for r in report.rows), key=lambda s: STAGE_ORDER.index(s) if s in STAGE_ORDER else -1)
    values = [r.A for r in report.rows if r.stage == last]
    return {
        "probe_A": sum(values) / len(values),
        "probe_n": len(values),
        "stage": last,
        "cases": report.cases,
    }
