"""Split-level metrics over episode records (DESIGN §6).

Errored episodes are counted (`n`, `errors`, `error_causes`) but left out of every rate and
per-task mean, so a provider outage does not read as agent failures. A figure over nothing (no
finished episode, or no action for grounding) is None, shown as "n/a" (`show`), never as 0 or 1.
Tokens of calls served from the cache are the original call's, so they are included in the
per-task figures; `cached_calls` says how many."""

from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Sequence

from pydantic import BaseModel, Field

from evu_programs.records import EpisodeRecord

__all__ = [
    "wilson_interval",
    "proportion_text",
    "fisher_exact",
    "mcnemar_exact",
    "sign_flip_exact",
    "holm_adjust",
    "SplitSummary",
    "summarize",
    "format_summary",
    "error_headline",
    "show",
    "NA",
]

#: How a figure over nothing is shown.
NA = "n/a"
#: Error causes kept per summary (most common first).
_CAUSES_KEPT = 5


def show(value: float | None, spec: str = ".1f") -> str:
    """`value` formatted with `spec` (e.g. ".1f", ".1%", ",.0f"), or "n/a" when it is None."""
    return NA if value is None else format(value, spec)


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


def proportion_text(k: int, n: int) -> str:
    """`k/n = p% (lo-hi%)`: a count of n with its Wilson 95% interval, as every report writes it;
    "n/a" when n is 0."""
    if n <= 0:
        return "n/a"
    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} = {k / n:.0%} ({lo:.0%}-{hi:.0%})"


def fisher_exact(a: int, b: int, c: int, d: int) -> float:
    """Two-sided p-value of Fisher's exact test on the 2x2 table [[a, b], [c, d]] (e.g. arm 1:
    a successes, b failures; arm 2: c successes, d failures): the total hypergeometric
    probability, with the table's margins fixed, of every table no more likely than this one."""
    if min(a, b, c, d) < 0:
        raise ValueError(f"a 2x2 table of counts cannot hold a negative cell: {[[a, b], [c, d]]}")
    row1, col1, n = a + b, a + c, a + b + c + d
    if n == 0:
        return 1.0
    lo, hi = max(0, col1 - (n - row1)), min(row1, col1)

    def weight(x: int) -> int:  # tables counted with the margins fixed: C(row1, x) C(row2, col1 - x)
        return math.comb(row1, x) * math.comb(n - row1, col1 - x)

    observed = weight(a)
    # Integer weights: ties with the observed table compare exactly (no float tolerance needed).
    tail = sum(w for w in map(weight, range(lo, hi + 1)) if w <= observed)
    return min(1.0, tail / math.comb(n, col1))


def mcnemar_exact(a_only: int, b_only: int) -> float:
    """Two-sided p-value of McNemar's exact test for two arms played on the same tasks: of the
    tasks one arm solved and the other did not (`a_only` and `b_only`), the binomial probability
    under a fair coin of a split at least as uneven as this one. Tasks both arms solved, or
    neither did, say nothing about which is better and do not enter."""
    if min(a_only, b_only) < 0:
        raise ValueError(f"discordant counts cannot be negative: {a_only}, {b_only}")
    n, low = a_only + b_only, min(a_only, b_only)
    if n == 0:
        return 1.0
    # Integer sums, then one division: exact for any n the report meets.
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(low + 1)) / 2**n)


def sign_flip_exact(differences: Sequence[int]) -> float:
    """Two-sided p-value of the exact sign-flip (randomization) test on integer `differences`,
    one a unit (e.g. a task's wins of arm a minus arm b, summed over the seeds that played it):
    under the null each unit's sign is a fair coin, independently; the p-value is the share of
    the 2^n sign patterns whose sum is at least as far from 0 as the observed one. Zeros do not
    move the sum and drop out. With one difference of +-1 a unit it is `mcnemar_exact`."""
    counts: dict[int, int] = {0: 1}  # sum -> number of sign patterns reaching it
    for d in (abs(int(x)) for x in differences):
        if d:
            shifted: dict[int, int] = {}
            for total, ways in counts.items():
                for moved in (total + d, total - d):
                    shifted[moved] = shifted.get(moved, 0) + ways
            counts = shifted
    observed = abs(sum(int(x) for x in differences))
    patterns = sum(counts.values())
    return min(1.0, sum(w for total, w in counts.items() if abs(total) >= observed) / patterns)


def holm_adjust(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjustment of a family of p-values, in their given order: the i-th
    smallest is multiplied by (m - i + 1), kept from falling below the one before it, and capped
    at 1. An adjusted value below alpha rejects that hypothesis with the family-wise error rate
    held at alpha, whatever the dependence between the tests."""
    m = len(p_values)
    adjusted = [1.0] * m
    running = 0.0
    for rank, index in enumerate(sorted(range(m), key=lambda i: p_values[i])):
        running = max(running, min(1.0, (m - rank) * p_values[index]))
        adjusted[index] = running
    return adjusted


class SplitSummary(BaseModel):
    """Aggregates of one split (or one task type of it). Rates and means skip errored episodes;
    each is None when no episode finished (grounding: when no action was taken)."""

    n: int = Field(description="Episodes, errored ones included.")
    errors: int = Field(description="Episodes that ended in an error (excluded from rates and means).")
    error_causes: dict[str, int] = Field(
        default_factory=dict,
        description="The most common error messages (a message stands for those that differ from it "
        "only in numbers) and how many episodes each ended, most common first.",
    )
    successes: int
    success_rate: float | None = Field(description="successes / (n - errors); None when nothing finished.")
    success_ci: tuple[float, float] | None = Field(
        description="95% Wilson interval of success_rate; None when nothing finished."
    )
    mean_score: float | None
    mean_steps: float | None = Field(description="Turns: env steps per finished episode.")
    invalid_actions: int = Field(description="Actions the env rejected, summed over finished episodes.")
    grounding_rate: float | None = Field(
        description="Valid actions / actions over the finished episodes; None when no action was taken."
    )
    prompt_tokens_per_task: float | None
    completion_tokens_per_task: float | None
    tokens_per_task: float | None = Field(description="Prompt + completion tokens per finished episode.")
    lm_calls_per_task: float | None
    cached_calls: int = Field(description="LM calls served from the cache (tokens are the original's).")
    lm_latency_per_task_s: float | None
    wall_time_per_task_s: float | None
    legacy_rate: float | None = Field(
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


def _mean(total: float, count: int) -> float | None:
    return total / count if count else None


def _causes(records: Sequence[EpisodeRecord]) -> dict[str, int]:
    """Error messages grouped when they differ only in numbers (ids, seconds, counts); each group
    is named by its first message."""
    groups: Counter[str] = Counter()
    first: dict[str, str] = {}
    for record in records:
        if record.error is None:
            continue
        key = re.sub(r"\d+", "#", record.error)
        groups[key] += 1
        first.setdefault(key, record.error)
    return {first[key]: count for key, count in groups.most_common(_CAUSES_KEPT)}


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
        error_causes=_causes(records),
        successes=successes,
        success_rate=_mean(successes, k),
        success_ci=wilson_interval(successes, k) if k else None,
        mean_score=_mean(sum(r.score for r in done), k),
        mean_steps=_mean(steps, k),
        invalid_actions=invalid,
        grounding_rate=_mean(steps - invalid, steps),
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


def error_headline(summary: SplitSummary) -> str | None:
    """'6 of 6 episodes ended in error: <the most common cause>' (None when none did)."""
    if not summary.errors:
        return None
    causes = list(summary.error_causes.items())
    text = f"{summary.errors} of {summary.n} episodes ended in error"
    if summary.finished:
        text += " (left out of every rate and mean)"
    if causes:
        cause, count = causes[0]
        text += f": {cause}"
        if count < summary.errors:
            text += f" ({count} of them; other causes too, see each episode's `error`)"
    return text


def format_summary(summary: SplitSummary) -> str:
    """The lines printed at the end of `evu run`: the errors first when episodes errored, then
    success, score and tokens, then cost and the legacy rate; a figure over nothing reads n/a."""
    s = summary
    if s.success_ci is not None:
        lo, hi = s.success_ci
        success = (
            f"success {s.successes}/{s.finished} = {show(s.success_rate, '.1%')} (95% CI {lo:.1%}-{hi:.1%})"
        )
    else:
        success = f"success {NA} (no episode finished)"
    tokens = f"tokens/task {show(s.tokens_per_task, ',.0f')}"
    if s.tokens_per_task is not None:
        tokens += (
            f" ({show(s.prompt_tokens_per_task, ',.0f')} prompt"
            f" + {show(s.completion_tokens_per_task, ',.0f')} completion)"
        )
    first = f"{success} | mean score {show(s.mean_score)} | {tokens}"
    latency = show(s.lm_latency_per_task_s, ".2f") + ("s" if s.lm_latency_per_task_s is not None else "")
    second = (
        f"turns {show(s.mean_steps)} | grounding {show(s.grounding_rate, '.3f')} | "
        f"LM latency/task {latency} | cached calls {s.cached_calls} | "
        f"errors {s.errors} | legacy 'done' rate (not success) {show(s.legacy_rate, '.1%')}"
    )
    headline = error_headline(s)
    return "\n".join(([headline] if headline else []) + [first, second])
