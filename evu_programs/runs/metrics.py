"""Split-level metrics over episode records (DESIGN §6).

Errored episodes are counted (`n`, `errors`) but left out of every rate and per-task mean, so a
provider outage does not read as agent failures. Tokens of calls served from the cache are the
original call's, so they are included in the per-task figures; `cached_calls` says how many."""

from __future__ import annotations

import math
from collections.abc import Sequence

from pydantic import BaseModel, Field

from evu_programs.records import EpisodeRecord

__all__ = ["wilson_interval", "SplitSummary", "summarize", "format_summary"]


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (z=1.96: 95%); (0, 1) when n == 0."""
    if n <= 0:
        return (0.0, 1.0)
    if not 0 <= successes <= n:
        raise ValueError(f"successes={successes} outside [0, n={n}]")
    p = successes / n
    z2 = z * z
    denom = 1 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    # Clamp float noise at the ends (0/n and n/n give exact 0 and 1 bounds).
    return (max(0.0, centre - half), min(1.0, centre + half))


class SplitSummary(BaseModel):
    """Aggregates of one split (or one task type of it). Rates and means skip errored episodes."""

    n: int = Field(description="Episodes, errored ones included.")
    errors: int = Field(description="Episodes that ended in an error (excluded from rates and means).")
    successes: int
    success_rate: float = Field(description="successes / (n - errors); 0 when nothing finished.")
    success_ci: tuple[float, float] = Field(description="95% Wilson interval of success_rate.")
    mean_score: float
    mean_steps: float = Field(description="Turns: env steps per finished episode.")
    invalid_actions: int = Field(description="Actions the env rejected, summed over finished episodes.")
    grounding_rate: float = Field(description="Valid actions / actions over the split (1.0 if no action).")
    prompt_tokens_per_task: float
    completion_tokens_per_task: float
    tokens_per_task: float = Field(description="Prompt + completion tokens per finished episode.")
    lm_calls_per_task: float
    cached_calls: int = Field(description="LM calls served from the cache (tokens are the original's).")
    lm_latency_per_task_s: float
    wall_time_per_task_s: float
    legacy_rate: float = Field(
        description="LEGACY (reference code's) outcome: share of finished episodes that ended `done` "
        "before the step limit, whatever the score. For comparison with published figures only."
    )
    per_task_type: dict[str, SplitSummary] = Field(
        default_factory=dict, description="The same figures per task type (one level, not nested)."
    )

    @property
    def finished(self) -> int:
        """Episodes that ended without an error (the denominator of every rate and mean)."""
        return self.n - self.errors


def _task_type(record: EpisodeRecord) -> str:
    return record.task.task_type or record.task.name


def _mean(total: float, count: int) -> float:
    return total / count if count else 0.0


def _aggregate(records: Sequence[EpisodeRecord]) -> SplitSummary:
    done = [r for r in records if r.error is None]
    k = len(done)
    successes = sum(1 for r in done if r.success)
    steps = sum(r.steps for r in done)
    invalid = sum(r.invalid_actions for r in done)
    prompt = sum(r.prompt_tokens for r in done)
    completion = sum(r.completion_tokens for r in done)
    return SplitSummary(
        n=len(records),
        errors=len(records) - k,
        successes=successes,
        success_rate=_mean(successes, k),
        success_ci=wilson_interval(successes, k),
        mean_score=_mean(sum(r.score for r in done), k),
        mean_steps=_mean(steps, k),
        invalid_actions=invalid,
        grounding_rate=(steps - invalid) / steps if steps else 1.0,
        prompt_tokens_per_task=_mean(prompt, k),
        completion_tokens_per_task=_mean(completion, k),
        tokens_per_task=_mean(prompt + completion, k),
        lm_calls_per_task=_mean(sum(r.lm_calls for r in done), k),
        cached_calls=sum(r.cached_calls for r in done),
        lm_latency_per_task_s=_mean(sum(r.lm_latency_s for r in done), k),
        wall_time_per_task_s=_mean(sum(r.wall_time_s for r in done), k),
        legacy_rate=_mean(sum(1 for r in done if r.legacy_done), k),
    )


def summarize(records: Sequence[EpisodeRecord]) -> SplitSummary:
    """Summarise a split's episodes, with a one-level breakdown per task type (else task name)."""
    summary = _aggregate(records)
    by_type: dict[str, list[EpisodeRecord]] = {}
    for record in records:
        by_type.setdefault(_task_type(record), []).append(record)
    summary.per_task_type = {name: _aggregate(group) for name, group in sorted(by_type.items())}
    return summary


def format_summary(summary: SplitSummary) -> str:
    """Two lines for the end of `evu run`: success, score and tokens, then cost and the legacy rate."""
    lo, hi = summary.success_ci
    first = (
        f"success {summary.successes}/{summary.finished} = {summary.success_rate:.1%} "
        f"(95% CI {lo:.1%}-{hi:.1%}) | mean score {summary.mean_score:.1f} | "
        f"tokens/task {summary.tokens_per_task:,.0f} "
        f"({summary.prompt_tokens_per_task:,.0f} prompt"
        f" + {summary.completion_tokens_per_task:,.0f} completion)"
    )
    second = (
        f"turns {summary.mean_steps:.1f} | grounding {summary.grounding_rate:.3f} | "
        f"LM latency/task {summary.lm_latency_per_task_s:.2f}s | cached calls {summary.cached_calls} | "
        f"errors {summary.errors} | legacy 'done' rate (not success) {summary.legacy_rate:.1%}"
    )
    return f"{first}\n{second}"
