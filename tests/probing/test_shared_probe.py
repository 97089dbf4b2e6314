"""The shared probe: the case-level bootstrap, the case rule, and two variants probed on the same
cases of one set of trajectories (the scripted ScienceWorld runs, which play the same actions)
with an LM that serves scripted log-probabilities."""

from __future__ import annotations

import math
from typing import Any

import pytest

from evu_programs.errors import EvuError
from evu_programs.probing.prober import LogitProber
from evu_programs.probing.shared import (
    bootstrap_ci,
    build_shared_set,
    matched_stage,
    probe_shared,
    shared_kind,
    write_rows,
)
from evu_programs.records import StepRecord


class KeywordLM:
    """Answers the first token of a yes/no question with log-probabilities that depend on how
    many of the question's words the context before it contains (so stages read differently)."""

    model = "scripted/keyword"

    def __init__(self) -> None:
        self.contexts: list[list[dict[str, Any]]] = []

    def __call__(self, messages: list[dict[str, Any]], **kwargs: Any) -> list[dict[str, Any]]:
        *context, turn = messages
        self.contexts.append(context)
        words = {w.strip("?.,").lower() for w in turn["content"].split("Question:")[-1].split()}
        text = " ".join(str(m.get("content", "")) for m in context).lower()
        hits = sum(1 for w in words if len(w) > 3 and w in text)
        yes = math.log(min(0.9, 0.2 + 0.1 * hits))
        top = [{"token": "Yes", "logprob": yes}, {"token": "No", "logprob": math.log(0.95 - math.exp(yes))}]
        return [
            {"text": "Yes", "logprobs": {"content": [{"token": "Yes", "logprob": yes, "top_logprobs": top}]}}
        ]


def test_all_equal_values_give_a_zero_width_interval():
    assert bootstrap_ci([0.7] * 9) == pytest.approx((0.7, 0.7))
    assert bootstrap_ci([]) is None


def test_a_seed_reproduces_and_another_seed_differs():
    values = [0.1, -0.4, 1.3, 0.0, 2.2, -1.0, 0.5]
    assert bootstrap_ci(values, seed=7) == bootstrap_ci(values, seed=7)
    assert bootstrap_ci(values, seed=7) != bootstrap_ci(values, seed=8)
    lo, hi = bootstrap_ci(values, seed=7)
    assert lo < sum(values) / len(values) < hi


def test_a_binary_mean_gets_the_normal_interval():
    values = [0.0] * 100 + [1.0] * 100  # mean 0.5, standard error 0.5 / sqrt(200)
    lo, hi = bootstrap_ci(values, resamples=4000, seed=1)
    half = 1.96 * 0.5 / math.sqrt(200)
    assert lo == pytest.approx(0.5 - half, abs=0.01) and hi == pytest.approx(0.5 + half, abs=0.01)


def test_a_bad_level_is_refused():
    with pytest.raises(ValueError):
        bootstrap_ci([1.0], level=1.0)


@pytest.mark.parametrize(
    ("before", "now", "kind"),
    [
        (("go to kitchen", False), ("go to hallway", True), "contradiction"),
        (("go to kitchen", False), ("go to kitchen", False), "rejected-repeat"),
        (("open door", True), ("open door", True), "effect-repeat"),
        (("go to kitchen", True), ("pick up knife", True), None),
        (("", False), ("look around", True), None),  # nothing was sent, so nothing was contradicted
    ],
)
def test_the_case_rule(before, now, kind):
    a, b = (StepRecord(t=i, action=x, valid=v) for i, (x, v) in enumerate((before, now)))
    assert shared_kind(a, b) == kind


def test_matched_stages():
    assert matched_stage("react") == "subsequent"
    assert matched_stage("react+evu") == "current"


def test_two_variants_are_probed_on_the_same_cases(scripted_runs, sw_engine, tmp_path):
    runs = [scripted_runs[("react", "fused")], scripted_runs[("react+evu", "fused")]]
    shared = build_shared_set(runs, per_case=2, env=sw_engine)
    # the script: t=1 repeats a pick-up that worked, t=3 a refused move, t=4 moves on after it
    assert [(c.t, c.kind) for c in shared.cases] == [
        (1, "effect-repeat"),
        (3, "rejected-repeat"),
        (4, "contradiction"),
    ]
    assert all(len(c.questions) == 2 for c in shared.cases)
    lm = KeywordLM()
    rows = {v: probe_shared(shared, v, LogitProber(lm), seed=3) for v in ("react", "react+evu")}
    for row in rows.values():
        assert row.n == 3 and [(c.episode_id, c.t) for c in row.cases] == [
            (c.episode_id, c.t) for c in shared.cases
        ]
        assert row.ci is not None and row.ci[0] <= row.A <= row.ci[1]
        assert row.A == pytest.approx(sum(c.matched for c in row.cases) / 3)
    assert rows["react"].stage == "subsequent" and rows["react"].updated_A is None
    assert rows["react+evu"].stage == "current" and rows["react+evu"].updated_ci is not None
    # both matched stages are the prompt of step t, read from each variant's own run
    for variant in ("react", "react+evu"):
        record = next(iter(shared.records[variant].values()))
        for case in shared.cases:
            prompt = record.trajectory[case.t].calls[0].messages
            assert prompt in lm.contexts
    # the same readings again (the bootstrap seeded), and a differing seed moves only the interval
    again = probe_shared(shared, "react+evu", LogitProber(KeywordLM()), seed=3)
    assert again.model_dump() == rows["react+evu"].model_dump()
    written = write_rows(shared, list(rows.values()), tmp_path)
    assert '"contradiction"' in written.read_text() and "definition" in written.read_text()


def test_one_run_per_variant(scripted_runs, sw_engine):
    runs = [scripted_runs[("react+evu", "fused")], scripted_runs[("react+evu", "chained")]]
    with pytest.raises(EvuError, match="one per variant"):
        build_shared_set(runs, env=sw_engine)


def test_a_variant_outside_the_set_is_named(scripted_runs, sw_engine):
    shared = build_shared_set([scripted_runs[("react", "fused")]], max_cases=1, env=sw_engine)
    assert len(shared.cases) == 1
    with pytest.raises(EvuError, match="no run of variant 'react\\+evu'"):
        probe_shared(shared, "react+evu", LogitProber(KeywordLM()))
