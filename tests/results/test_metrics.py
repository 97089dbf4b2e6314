"""Split metrics: Wilson interval, Fisher's exact test, grounding arithmetic, per-type breakdown,
errored episodes, and figures over nothing (n/a, never 0 or 1)."""

from __future__ import annotations

import pytest

from evu_programs.envs.base import Task
from evu_programs.records import EpisodeRecord
from evu_programs.results.metrics import (
    error_headline,
    fisher_exact,
    format_summary,
    holm_adjust,
    mcnemar_exact,
    show,
    sign_flip_exact,
    summarize,
    wilson_interval,
)


def episode(i: int, *, task_type: str = "a", success: bool = False, steps: int = 10, invalid: int = 0,
            error: str | None = None, **extra) -> EpisodeRecord:  # fmt: skip
    task = Task(id=f"e/{task_type}/{i}", env="e", name=task_type, variation=i, task_type=task_type)
    return EpisodeRecord(
        episode_id=task.id, task=task, variant="react", mode="fused", success=success,
        score=100.0 if success else 20.0, steps=steps, invalid_actions=invalid, error=error, **extra,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [
        (5, 10, 0.236590, 0.763410),  # symmetric around 0.5
        (0, 10, 0.0, 0.277540),  # upper bound z^2 / (n + z^2)
        (10, 10, 0.722460, 1.0),
        (81, 263, 0.255288, 0.366211),  # roots of the score equation, solved by hand
        (1, 1, 0.206543, 1.0),
    ],
)
def test_wilson_known_values(k: int, n: int, lo: float, hi: float) -> None:
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-5)


@pytest.mark.parametrize(("k", "n"), [(3, 7), (81, 263), (19, 20)])
def test_wilson_bounds_solve_the_score_equation(k: int, n: int) -> None:
    # Both bounds p satisfy (k/n - p)^2 = z^2 p (1 - p) / n, independently of the closed form.
    z = 1.96
    for p in wilson_interval(k, n, z):
        assert (k / n - p) ** 2 == pytest.approx(z * z * p * (1 - p) / n, rel=1e-9)


def test_wilson_edge_cases() -> None:
    assert wilson_interval(0, 0) == (0.0, 1.0)
    narrow, wide = wilson_interval(50, 100), wilson_interval(50, 100, z=2.576)
    assert wide[0] < narrow[0] and wide[1] > narrow[1]
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


@pytest.mark.parametrize(
    ("table", "p"),
    [
        # margins 4/4: the tables x = 0..4 weigh 1, 16, 36, 16, 1 (of 70); x = 3 and all no likelier
        ((3, 1, 1, 3), 34 / 70),
        # 0 of 12 against 3 of 12: x = 0..3 weigh 220, 792, 792, 220 (of C(24, 3) = 2024)
        ((0, 12, 3, 9), 440 / 2024),
        ((0, 12, 0, 12), 1.0),  # every model at 0/12: no evidence of a difference
        ((5, 0, 0, 5), 2 / 252),  # the two extreme tables of C(10, 5) = 252
        ((1, 9, 11, 3), 0.0027594561852200836),  # a textbook example
        ((0, 0, 0, 0), 1.0),
    ],
)
def test_fisher_exact_known_values(table: tuple[int, int, int, int], p: float) -> None:
    assert fisher_exact(*table) == pytest.approx(p, rel=1e-12)
    a, b, c, d = table
    # the same table read with the arms or the outcomes swapped, or transposed
    for same in ((c, d, a, b), (b, a, d, c), (a, c, b, d)):
        assert fisher_exact(*same) == pytest.approx(p, rel=1e-12)


def test_fisher_exact_agrees_with_an_independent_implementation() -> None:
    stats = pytest.importorskip("scipy.stats")
    for table in [(2, 10, 7, 5), (0, 12, 6, 6), (12, 0, 11, 1), (3, 17, 9, 11), (1, 1, 1, 30)]:
        a, b, c, d = table
        assert fisher_exact(*table) == pytest.approx(stats.fisher_exact([[a, b], [c, d]]).pvalue, rel=1e-9)


def test_fisher_exact_refuses_a_negative_count() -> None:
    with pytest.raises(ValueError, match="negative"):
        fisher_exact(1, -1, 2, 3)


@pytest.mark.parametrize(
    ("a_only", "b_only", "p"),
    [
        (3, 6, 2 * (1 + 9 + 36 + 84) / 512),  # 9 split tasks: 0..3 of them weigh C(9, i) of 2^9
        (0, 5, 2 / 32),  # the most uneven split of 5: 1 of 32 either way
        (10, 1, 2 * (1 + 11) / 2048),
        (2, 3, 1.0),  # the two tails of 5 cover every split: capped at 1
        (4, 4, 1.0),
        (0, 0, 1.0),  # no task splits the arms: no evidence either way
    ],
)
def test_mcnemar_exact_known_values(a_only: int, b_only: int, p: float) -> None:
    assert mcnemar_exact(a_only, b_only) == pytest.approx(p, rel=1e-12)
    assert mcnemar_exact(b_only, a_only) == pytest.approx(p, rel=1e-12)  # two-sided: the arms swap


def test_mcnemar_exact_is_sharper_than_fisher_on_paired_tasks() -> None:
    # 20 tasks: both arms solve 8, the first alone 7, neither 5. Unpaired, 15/20 against 8/20
    # is borderline; paired, 7 to 0 of the tasks that split them is not.
    assert fisher_exact(15, 5, 8, 12) > 0.05
    assert mcnemar_exact(7, 0) == pytest.approx(2 / 128) and mcnemar_exact(7, 0) < 0.05


def test_mcnemar_exact_refuses_a_negative_count() -> None:
    with pytest.raises(ValueError, match="negative"):
        mcnemar_exact(-1, 2)


def test_grounding_rate_is_pooled_over_actions_not_averaged_over_episodes() -> None:
    records = [episode(0, steps=10, invalid=5), episode(1, steps=30, invalid=0)]
    s = summarize(records)
    # pooled: 35 valid of 40 actions; a mean of per-episode rates would give 0.75
    assert s.grounding_rate == pytest.approx(35 / 40)
    assert s.invalid_actions == 5
    assert s.mean_steps == pytest.approx(20.0)


def test_rates_tokens_and_legacy() -> None:
    records = [
        episode(0, success=True, prompt_tokens=1000, completion_tokens=100, lm_calls=10, cached_calls=4,
                lm_latency_s=2.0, wall_time_s=3.0, legacy_done=True),
        episode(1, success=False, prompt_tokens=3000, completion_tokens=300, lm_calls=30,
                lm_latency_s=4.0, wall_time_s=5.0, legacy_done=True),
        episode(2, success=False, prompt_tokens=2000, completion_tokens=200, lm_calls=20),
    ]  # fmt: skip
    s = summarize(records)
    assert (s.n, s.errors, s.successes) == (3, 0, 1)
    assert s.success_rate == pytest.approx(1 / 3)
    assert s.success_ci == pytest.approx(wilson_interval(1, 3))
    assert s.mean_score == pytest.approx(140 / 3)
    assert s.prompt_tokens_per_task == pytest.approx(2000)
    assert s.completion_tokens_per_task == pytest.approx(200)
    assert s.tokens_per_task == pytest.approx(2200)
    assert s.lm_calls_per_task == pytest.approx(20)
    assert s.cached_calls == 4
    assert s.lm_latency_per_task_s == pytest.approx(2.0)
    assert s.wall_time_per_task_s == pytest.approx(8 / 3)
    assert s.legacy_rate == pytest.approx(2 / 3)  # labelled legacy: 'done', not success


def test_errored_episodes_are_counted_but_not_rated() -> None:
    records = [
        episode(0, success=True, prompt_tokens=100),
        episode(1, success=False, prompt_tokens=300),
        episode(2, error="RateLimitError: provider said no", prompt_tokens=99999, steps=3, invalid=3),
    ]
    s = summarize(records)
    assert (s.n, s.errors, s.successes) == (3, 1, 1)
    assert s.success_rate == pytest.approx(0.5)
    assert s.success_ci == pytest.approx(wilson_interval(1, 2))
    assert s.prompt_tokens_per_task == pytest.approx(200)
    assert s.invalid_actions == 0 and s.grounding_rate == 1.0  # the errored episode's 3 invalid left out
    assert s.error_causes == {"RateLimitError: provider said no": 1}


FIGURES = ("success_rate", "success_ci", "mean_score", "mean_steps", "grounding_rate", "tokens_per_task",
           "prompt_tokens_per_task", "completion_tokens_per_task", "lm_calls_per_task",
           "lm_latency_per_task_s", "wall_time_per_task_s", "legacy_rate")  # fmt: skip


def test_all_errored_split_has_no_figures_only_counts() -> None:
    s = summarize([episode(0, error="boom"), episode(1, error="boom")])
    assert (s.n, s.errors, s.successes, s.invalid_actions, s.cached_calls) == (2, 2, 0, 0, 0)
    assert {name: getattr(s, name) for name in FIGURES} == dict.fromkeys(FIGURES)
    empty = summarize([])
    assert empty.n == 0 and empty.success_rate is None and empty.grounding_rate is None


def test_grounding_over_zero_actions_is_none_not_one() -> None:
    # two finished episodes that took no action: nothing was grounded, nothing to rate
    s = summarize([episode(0, steps=0), episode(1, steps=0)])
    assert s.finished == 2 and s.success_rate == 0.0 and s.mean_steps == 0.0
    assert s.grounding_rate is None
    assert episode(0, steps=0).grounding_rate is None
    assert episode(0, steps=4, invalid=1).grounding_rate == 0.75
    # an episode without actions does not weigh on the pooled rate of those with actions
    assert summarize([episode(0, steps=0), episode(1, steps=4, invalid=1)]).grounding_rate == 0.75


def test_error_causes_group_messages_that_differ_in_numbers_only() -> None:
    records = [
        episode(0, error="TimeoutError: no reply after 30 s from game 1"),
        episode(1, error="TimeoutError: no reply after 31 s from game 2"),
        episode(2, error="ValueError: bad grammar"),
        episode(3),
    ]
    s = summarize(records)
    assert list(s.error_causes.items()) == [("TimeoutError: no reply after 30 s from game 1", 2),
                                            ("ValueError: bad grammar", 1)]  # fmt: skip
    headline = error_headline(s)
    assert headline.startswith("3 of 4 episodes ended in error (left out of every rate and mean): Timeout")
    assert "2 of them" in headline
    assert error_headline(summarize([episode(0)])) is None


def test_summary_of_an_all_errored_run_leads_with_the_errors_and_shows_na() -> None:
    # the ALFWorld case of issue 25: 6 episodes, 6 errors, no action taken
    cause = "MissingDataError: no game files under ~/.cache/alfworld"
    lines = format_summary(summarize([episode(i, steps=0, error=cause) for i in range(6)])).splitlines()
    assert lines[0] == f"6 of 6 episodes ended in error: {cause}"
    assert lines[1].startswith("success n/a (no episode finished) | mean score n/a | tokens/task n/a")
    assert "grounding n/a" in lines[2] and "1.000" not in "\n".join(lines) and "0.0%" not in "\n".join(lines)
    assert "errors 6" in lines[2] and "legacy 'done' rate (not success) n/a" in lines[2]


def test_show_formats_or_says_na() -> None:
    assert (show(0.25, ".1%"), show(1234.5, ",.0f"), show(None, ".3f")) == ("25.0%", "1,234", "n/a")


def test_per_task_type_split() -> None:
    records = [
        episode(0, task_type="boil", success=True),
        episode(1, task_type="boil", success=False),
        episode(2, task_type="find", success=True),
        episode(3, task_type="find", error="boom"),
    ]
    s = summarize(records)
    assert set(s.per_task_type) == {"boil", "find"}
    boil, find = s.per_task_type["boil"], s.per_task_type["find"]
    assert (boil.n, boil.successes, boil.success_rate) == (2, 1, 0.5)
    assert (find.n, find.errors, find.success_rate) == (2, 1, 1.0)
    assert boil.per_task_type == {} and find.per_task_type == {}  # one level only
    assert s.success_rate == pytest.approx(2 / 3)


def test_task_type_falls_back_to_task_name() -> None:
    task = Task(id="e/x/0", env="e", name="x")
    record = EpisodeRecord(episode_id=task.id, task=task, variant="react", mode="fused")
    assert set(summarize([record]).per_task_type) == {"x"}


def test_format_summary_mentions_the_headline_figures() -> None:
    s = summarize([episode(0, success=True, prompt_tokens=1200, completion_tokens=34), episode(1)])
    text = format_summary(s)
    assert len(text.splitlines()) == 2
    assert "success 1/2 = 50.0%" in text
    assert "tokens/task 617" in text
    assert "mean score 60.0" in text
    assert "legacy" in text


def test_proportion_text_writes_the_count_the_rate_and_the_interval():
    from evu_programs.results.metrics import proportion_text

    assert proportion_text(3, 20) == "3/20 = 15% (5%-36%)"
    assert proportion_text(0, 12) == "0/12 = 0% (0%-24%)"
    assert proportion_text(0, 0) == "n/a"


@pytest.mark.parametrize(
    ("differences", "p"),
    [
        ([2, 1, -1], 6 / 8),  # sums of +-2 +-1 +-1: 4 2 2 0 0 -2 -2 -4; |sum| >= 2 in 6 of 8
        ([3, 3], 2 / 4),  # 6, 0, 0, -6: only the two extremes reach 6
        ([0, 0, 1], 1.0),  # zeros drop out: one unit of 1 is a fair coin
        ([], 1.0),
    ],
)
def test_sign_flip_exact_known_values(differences: list[int], p: float) -> None:
    assert sign_flip_exact(differences) == pytest.approx(p, rel=1e-12)
    assert sign_flip_exact([-d for d in differences]) == pytest.approx(p, rel=1e-12)


def test_sign_flip_exact_on_units_of_one_is_mcnemar() -> None:
    for a_only, b_only in [(7, 0), (3, 6), (10, 1), (4, 4)]:
        units = [1] * a_only + [-1] * b_only
        assert sign_flip_exact(units) == pytest.approx(mcnemar_exact(a_only, b_only), rel=1e-12)


@pytest.mark.parametrize(
    ("raw", "adjusted"),
    [
        # sorted 0.01, 0.02, 0.04 times 3, 2, 1: 0.03, 0.04, 0.04 (the last kept from falling)
        ([0.04, 0.01, 0.02], [0.04, 0.03, 0.04]),
        ([0.5, 0.6], [1.0, 1.0]),  # capped at 1
        ([0.2], [0.2]),  # a family of one is not adjusted
        ([], []),
    ],
)
def test_holm_adjust_known_values(raw: list[float], adjusted: list[float]) -> None:
    assert holm_adjust(raw) == pytest.approx(adjusted, rel=1e-12)
