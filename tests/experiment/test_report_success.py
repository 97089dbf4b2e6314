"""The comparison report's success tests, on rows built by hand: Fisher's test over the counts,
McNemar's over the tasks both arms played, and the spread across seeds."""

from __future__ import annotations

import pytest

from evu_programs.experiment.metrics import EvalRow
from evu_programs.experiment.report import (
    _order_lines,
    _seed_lines,
    _seed_pair_lines,
    _test_lines,
    paired,
    probe_orders,
    seed_pair_tests,
    seed_summary,
    success_tests,
)
from evu_programs.results.metrics import holm_adjust, mcnemar_exact


def row(
    variant: str, solved: str, seed: int | None = None, model: str = "sft", probe: float | None = None
) -> EvalRow:
    """A row over tasks t0, t1, ...: `solved` reads '1' for a success, '0' for a failure, '-' for a
    task the row did not finish; `probe` its shared-probe value."""
    outcomes = {f"t{i}": c == "1" for i, c in enumerate(solved) if c != "-"}
    return EvalRow(
        model=model,
        variant=variant,
        decoding="actions",
        seed=seed,
        episodes=len(solved),
        errors=solved.count("-"),
        successes=sum(outcomes.values()),
        success_rate=sum(outcomes.values()) / len(outcomes) if outcomes else None,
        outcomes=outcomes,
        probe_A=probe,
    )


def test_paired_counts_only_the_tasks_both_finished() -> None:
    a, b = row("react", "1100110-"), row("react+evu", "1010-011")
    pair = paired(a, b)
    assert pair is not None
    # shared finished tasks t0-t3, t5, t6: (1,1) (1,0) (0,1) (0,0) (1,0) (0,1)
    assert (pair["tasks"], pair["both"], pair["a_only"], pair["b_only"], pair["neither"]) == (6, 1, 2, 2, 1)
    assert pair["mcnemar_p"] == 1.0
    lopsided = paired(a, row("react+dbi", "0000000-"))  # t0, t1, t4, t5: the first alone
    assert lopsided is not None and (lopsided["a_only"], lopsided["b_only"]) == (4, 0)
    assert lopsided["mcnemar_p"] == pytest.approx(2 / 16)
    assert paired(a, row("react+dbi", "")) is None  # nothing shared (e.g. a row saved before outcomes)


def test_success_tests_pair_the_arms_of_one_seed() -> None:
    rows = [
        row("react", "1111111000", seed=0),
        row("react+evu", "0000000000", seed=0),
        row("react", "1010101010", seed=1),
        row("react+evu", "1010101010", seed=1),
        row("react+evu", "1111111111", model="base"),  # an untrained row is not tested
    ]
    tests = success_tests(rows)
    assert [(t["seed"], t["a"], t["b"]) for t in tests] == [
        (0, "sft react seed 0 (actions)", "sft react+evu seed 0 (actions)"),
        (1, "sft react seed 1 (actions)", "sft react+evu seed 1 (actions)"),
    ]
    first, second = tests
    # 7/10 against 0/10: Fisher sees the counts, McNemar the 7 tasks that the first arm alone solved
    assert first["fisher_p"] == pytest.approx(0.00309597523, rel=1e-6)
    assert first["paired"]["a_only"] == 7 and first["paired"]["mcnemar_p"] == pytest.approx(2 / 128)
    assert second["fisher_p"] == 1.0
    assert second["paired"]["both"] == 5 and second["paired"]["mcnemar_p"] == 1.0
    line = _test_lines(tests)[0]
    assert "7/10 against" in line and "Fisher p = 0.0031" in line and "McNemar exact p = 0.0156" in line


def test_seed_summary_spreads_each_arm_over_its_seeds() -> None:
    rows = [row("react", "1100", seed=0), row("react", "1110", seed=1), row("react", "11-1", seed=2)]
    (summary,) = seed_summary(rows)
    assert summary["seeds"] == [0, 1, 2] and summary["rates"] == [0.5, 0.75, 1.0]
    assert summary["mean"] == pytest.approx(0.75) and summary["sd"] == pytest.approx(0.25)
    assert summary["pooled"] == [8, 11]  # the unfinished task is in no count


def test_the_probe_is_spread_over_seeds_and_ranked_seed_by_seed() -> None:
    rows = [
        row("react", "10", seed=0, probe=0.2),
        row("react+evu", "10", seed=0, probe=-0.1),
        row("react", "10", seed=1, probe=-0.3),
        row("react+evu", "10", seed=1, probe=0.1),
        row("react+evu", "10", seed=2),  # trained, not probed yet
        row("react+evu", "11", model="base", probe=0.9),  # untrained: in no order
    ]
    react, evu = seed_summary(rows)
    assert react["probes"] == [0.2, -0.3] and react["probe_mean"] == pytest.approx(-0.05)
    assert react["probe_sd"] == pytest.approx(0.5 / 2**0.5)  # two values 0.5 apart
    assert evu["probes"] == [-0.1, 0.1, None] and evu["probe_mean"] == pytest.approx(0.0)
    text = "\n".join(_seed_lines([react, evu]))
    assert "| react+evu | actions | 0, 1, 2 | -0.10, +0.10, n/a | +0.00 (0.14) |" in text
    orders = probe_orders(rows)
    assert [(o["seed"], [v for v, _ in o["order"]]) for o in orders] == [
        (0, ["react", "react+evu"]),
        (1, ["react+evu", "react"]),  # the order flips: one seed's ranking is not the method's
    ]
    lines = _order_lines(orders)
    assert "- actions, seed 1: react+evu (+0.10) > react (-0.30)" in lines
    assert _order_lines(orders[:1]) == []  # one seed: nothing beyond the main table


def test_arms_are_compared_across_seeds_with_the_task_as_the_unit() -> None:
    """ReAct alone solves one task on each of three seeds, twice the same task: the pooled 3 to 0
    would give McNemar p = 0.25 if the three were separate tasks, but t0 counts once with weight
    2, so the sign flip over tasks gives 0.5 (sums of +-2 +-1: 3 of 4 patterns below 3)."""
    rows = [
        row("react", "1100", seed=0),
        row("react+evu", "0100", seed=0),
        row("react", "1110", seed=1),
        row("react+evu", "0110", seed=1),
        row("react", "1001", seed=2),
        row("react+evu", "1000", seed=2),
        row("react+dbi", "1111", seed=0),  # one seed only: compared with nothing across seeds
        row("react", "1111", model="base"),  # untrained: not an arm
    ]
    (test,) = seed_pair_tests(rows)
    assert (test["a"], test["b"], test["seeds"]) == ("react", "react+evu", [0, 1, 2])
    assert test["per_seed"] == [[1, 0], [1, 0], [1, 0]]
    assert (test["a_ahead"], test["b_ahead"], test["seed_p"]) == (3, 0, pytest.approx(0.25))
    assert (test["a_only"], test["b_only"]) == (3, 0)
    assert test["task_p"] == pytest.approx(0.5) and mcnemar_exact(3, 0) == pytest.approx(0.25)
    lines = _seed_pair_lines([test])
    assert lines[0] == "## Arm against arm across training seeds"
    cells = "| react against react+evu | actions | 0, 1, 2 | 1/0, 1/0, 1/0 |"
    assert f"{cells} 3 against 0 (0.25; 0.25) | 3 against 0 (0.5; 0.5) |" in lines  # a family of one
    assert _seed_pair_lines([]) == []


def test_the_across_seed_p_values_are_holm_adjusted_over_the_pairs_of_a_decoding() -> None:
    """Three arms on two seeds make three pairs: each adjusted p is Holm's over those three."""
    rows = [
        row("react", "111111", seed=0),
        row("react", "111111", seed=1),
        row("react+evu", "000000", seed=0),
        row("react+evu", "000000", seed=1),
        row("react+dbi", "111100", seed=0),
        row("react+dbi", "111110", seed=1),
    ]
    tests = seed_pair_tests(rows)
    assert [(t["a"], t["b"]) for t in tests] == [
        ("react", "react+evu"),
        ("react", "react+dbi"),
        ("react+evu", "react+dbi"),
    ]
    for key in ("seed_p", "task_p"):
        raw = [t[key] for t in tests]
        assert [t[f"{key}_holm"] for t in tests] == holm_adjust(raw)
    # ReAct against EVU: 6 tasks that ReAct won on both seeds, 2^-5 two-sided; the smallest of
    # the three, so Holm multiplies it by 3.
    assert tests[0]["task_p"] == pytest.approx(2 / 2**6)
    assert tests[0]["task_p_holm"] == pytest.approx(3 * 2 / 2**6)
