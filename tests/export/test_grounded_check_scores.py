"""Belief precision and recall against the true observed state (`score_run`), the trivial baseline
writers beside it, and the SFT comparison's belief table, tests and plot built from them. All on
the light env's `fetch/0` (study -> garden, take the book -> cellar, drop it), whose counts are
worked out by hand below."""

from __future__ import annotations

from pathlib import Path

import pytest

import evu_programs as evu
from evu_programs.envs.facts import AGENT, TASK, Fact
from evu_programs.export.grounded.baselines import BASELINES
from evu_programs.export.grounded.check import (
    FACT_TYPES,
    BeliefComparison,
    BeliefScore,
    FactCounts,
    fact_type,
    score_episode,
    score_run,
)
from evu_programs.export.grounded.registry import env_facts
from evu_programs.export.grounded.tracker import walk
from evu_programs.records import EpisodeRecord
from evu_programs.testing.lightenv import LIGHT_SPEC

FETCH = ["go to garden", "take book", "go to cellar", "drop book"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """Expert episodes of three light tasks (stash, fetch, examine), annotated from the true state."""
    tasks = LIGHT_SPEC.tasks("seen")[:3]
    root = tmp_path_factory.mktemp("scores")
    return {
        variant: evu.annotate(variant, env=LIGHT_SPEC, tasks=tasks, annotator="env", out=root / variant).out
        for variant in ("react", "react+evu")
    }


@pytest.fixture(scope="module")
def annotated(runs) -> dict[str, list[EpisodeRecord]]:
    from evu_programs.runs.store import RunStore

    return {variant: list(RunStore(path).existing()) for variant, path in runs.items()}


@pytest.fixture()
def fetch(annotated) -> EpisodeRecord:
    record = next(r for r in annotated["react+evu"] if r.episode_id == "light/fetch/0")
    assert [s.action for s in record.trajectory] == FETCH
    return record


def with_beliefs(record: EpisodeRecord, beliefs: list[str | None]) -> EpisodeRecord:
    """`record` with step t's belief replaced by beliefs[t] (None: the step has no belief field)."""
    steps = [
        s.model_copy(update={"fields": {} if b is None else {"belief_state": b}})
        for s, b in zip(record.trajectory, beliefs, strict=True)
    ]
    return record.model_copy(update={"trajectory": steps})


def test_fact_types():
    assert fact_type(Fact(AGENT, "at", "hall")) == "location"
    assert fact_type(Fact(AGENT, "holding", "nothing")) == "holding"
    assert fact_type(Fact("key", "on", "table")) == fact_type(Fact("key", "in", "box")) == "object location"
    assert {fact_type(Fact("box", k, "x")) for k in ("open", "power", "is")} == {"object state"}
    assert fact_type(Fact(TASK, "done", "key is in drawer")) == "progress"
    assert set(FACT_TYPES) == {"location", "holding", "object location", "object state", "progress"}


def test_the_annotators_own_beliefs_score_full_marks_and_beat_every_baseline(annotated):
    comparison = score_run(annotated["react+evu"], LIGHT_SPEC)
    model = comparison.model
    assert model.episodes == 3 and model.steps == 16 and model.unchecked_steps == 0 and model.unread == 0
    for kind in ("location", "holding", "object location", "object state", "progress"):
        counts = model.by_type[kind]
        assert counts.stated == counts.correct == counts.knowable == counts.recalled > 0, kind
    assert (model.precision, model.recall, model.f1) == (1.0, 1.0, 1.0)
    assert model.total.stated < model.total.stated_steps  # persisting facts counted once
    assert list(comparison.baselines) == list(BASELINES)
    for name, baseline in comparison.baselines.items():
        assert baseline.steps == model.steps, name  # the same steps
        assert baseline.f1 is not None and baseline.f1 < 1.0 and baseline.recall < 1.0, name
    assert comparison.verdict == "better than every baseline"


def test_a_constant_holding_nothing_counted_by_hand(fetch):
    # holding: nothing is true at t0-t1 and false at t2-t3 (the book is held): two runs
    score = score_episode(LIGHT_SPEC, with_beliefs(fetch, ["holding: nothing"] * 4)).model
    held = score.by_type["holding"]
    assert (held.stated, held.correct, held.stated_steps, held.correct_steps) == (2, 1, 4, 2)
    # knowable holding facts: nothing (t0-t1, stated), book (t2-t3, not stated)
    assert (held.knowable, held.recalled, held.knowable_steps, held.recalled_steps) == (2, 1, 4, 2)
    # at study (t0), at garden (t1-t2), at cellar (t3): three runs, none stated
    where = score.by_type["location"]
    assert (where.stated, where.knowable, where.recalled, where.knowable_steps) == (0, 3, 0, 4)
    assert where.precision is None and where.recall == 0.0
    # basket in study (t0-t3), book in garden (t1), mug in garden (t1-t3), drawer in cellar (t3)
    placed = score.by_type["object location"]
    assert (placed.knowable, placed.knowable_steps, placed.recalled) == (4, 9, 0)
    # basket closed (t0-t3), drawer closed (t3)
    state = score.by_type["object state"]
    assert (state.knowable, state.knowable_steps) == (2, 5)
    total = score.total
    assert (total.precision, total.recall) == (pytest.approx(1 / 2), pytest.approx(1 / 11))
    assert (total.precision_steps, total.recall_steps) == (pytest.approx(2 / 4), pytest.approx(2 / 22))


def test_a_fact_counts_again_when_its_verdict_changes_or_it_leaves_the_belief(fetch):
    beliefs = [
        "at: study; mug: in garden",  # the mug is there, but not seen yet: not correct
        "at: garden; mug: in garden",  # now seen: a new verdict, counted again
        "mug: in garden",  # the same run: not counted again
        "at: cellar",
    ]
    score = score_episode(LIGHT_SPEC, with_beliefs(fetch, beliefs)).model
    where, placed = score.by_type["location"], score.by_type["object location"]
    assert (where.stated, where.correct) == (3, 3)
    assert (placed.stated, placed.correct, placed.stated_steps, placed.correct_steps) == (2, 1, 3, 2)
    # at garden is stated at t1, not at t2: a recalled run and a missed one
    assert (where.knowable, where.recalled, where.knowable_steps, where.recalled_steps) == (4, 3, 4, 3)

    # a step without a belief is not scored, and a fact stated on both sides of it counts twice
    gap = score_episode(LIGHT_SPEC, with_beliefs(fetch, ["basket: in study", None, "basket: in study", None]))
    assert gap.model.steps == 2 and gap.model.unchecked_steps == 0
    assert gap.model.by_type["object location"].stated == 2
    assert gap.baselines["constant"].steps == 2  # baselines are scored on the same steps
    kept = score_episode(LIGHT_SPEC, with_beliefs(fetch, ["basket: in study"] * 3 + [None]))
    assert kept.model.by_type["object location"].stated == 1


def test_steps_after_the_replay_diverges_are_not_scored(fetch):
    steps = list(fetch.trajectory)
    steps[1] = steps[1].model_copy(update={"observation": "You take the spoon."})
    diverged = score_episode(LIGHT_SPEC, fetch.model_copy(update={"trajectory": steps}))
    assert (diverged.model.steps, diverged.model.unchecked_steps) == (2, 2)
    assert all((b.steps, b.unchecked_steps) == (2, 2) for b in diverged.baselines.values())
    assert score_episode(LIGHT_SPEC, fetch).model.unchecked_steps == 0


def test_the_baseline_writers_on_the_fetch_path(fetch):
    facts = env_facts(LIGHT_SPEC)
    env = LIGHT_SPEC.make_env()
    try:
        moments = walk(facts, env, fetch.task, FETCH)
    finally:
        env.close()
    written = {
        name: [w(moments[: k + 1], FETCH[:k], facts) for k in range(4)] for name, w in BASELINES.items()
    }
    assert written["last observation"] == [
        "at: study; basket: in study, closed",
        "at: garden; book: in garden; mug: in garden",
        "holding: book",  # 'You take the book.'
        "at: cellar; drawer: in cellar, closed",
    ]
    assert written["last go-to + taken"] == [
        "holding: nothing",
        "at: garden; holding: nothing",
        "at: garden; holding: book",
        "at: cellar; holding: book",
    ]
    assert set(written["constant"]) == {"at: study; holding: nothing; basket: in study, closed"}


def test_a_belief_that_restates_the_observation_is_no_better_than_that_baseline(fetch):
    facts = env_facts(LIGHT_SPEC)
    env = LIGHT_SPEC.make_env()
    try:
        moments = walk(facts, env, fetch.task, FETCH)
    finally:
        env.close()
    copied = [BASELINES["last observation"](moments[: k + 1], FETCH[:k], facts) for k in range(4)]
    comparison = score_episode(LIGHT_SPEC, with_beliefs(fetch, copied))
    assert comparison.model.total == comparison.baselines["last observation"].total
    assert comparison.verdict == "no better than last observation"
    silent = score_episode(LIGHT_SPEC, with_beliefs(fetch, [""] * 4))
    assert silent.model.steps == 4 and silent.model.precision is None and silent.model.recall == 0.0
    assert silent.model.f1 == 0.0 and silent.verdict is not None and silent.verdict.startswith("no better")


def test_a_run_that_states_no_belief_is_not_replayed(annotated):
    comparison = score_run(annotated["react"], LIGHT_SPEC)
    assert comparison.model.steps == 0 and comparison.model.precision is None
    assert comparison.verdict is None and all(b.steps == 0 for b in comparison.baselines.values())


def test_counts_add_and_round_trip_as_json(annotated):
    records = annotated["react+evu"]
    one, two = score_run(records[:1], LIGHT_SPEC), score_run(records[1:], LIGHT_SPEC)
    both = score_run(records, LIGHT_SPEC)
    assert (one + two).model_dump() == both.model_dump()
    again = BeliefComparison.model_validate(both.model_dump(mode="json"))
    assert again.model_dump() == both.model_dump() and again.model.total.precision == 1.0
    assert FactCounts(stated=2, correct=1, knowable=4, recalled=1).f1 == pytest.approx(2 * 0.5 * 0.25 / 0.75)
    assert BeliefScore().total.f1 is None


# -- the SFT comparison's report ----------------------------------------------------------------


@pytest.fixture(scope="module")
def rows(runs):
    from evu_programs.experiment.metrics import eval_row

    return [eval_row("sft", variant, "none", path, LIGHT_SPEC, {}) for variant, path in runs.items()]


def test_rows_tables_and_tests(rows):
    from evu_programs.experiment.report import belief_table, markdown_table, success_tests

    react, evu_ = rows
    assert react.belief is None and react.belief_precision is None and react.belief_verdict is None
    assert (evu_.belief_precision, evu_.belief_recall) == (1.0, 1.0)
    assert evu_.belief_verdict == "better than every baseline" and evu_.belief is not None
    assert evu_.belief_stated == evu_.belief["model"]["total"]["stated_steps"] > 0
    table = markdown_table(rows).splitlines()
    assert "belief precision / recall" in table[0]
    assert "n/a (no belief stated)" in table[2] and "100% / 100%" in table[3]
    lines = belief_table(rows).splitlines()
    assert len(lines) == 2 + 1 + 1 + len(BASELINES)  # header, react (n/a), the model, each baseline
    assert lines[2].startswith("| sft react (none) | n/a")
    assert "**the model** (better than every baseline)" in lines[3]
    for line, name in zip(lines[4:], BASELINES, strict=True):
        assert line.startswith(f"|  | {name} |"), line
    tests = success_tests(rows)
    assert len(tests) == 1 and tests[0]["fisher_p"] == 1.0  # 3/3 against 3/3
    assert (tests[0]["a_successes"], tests[0]["b_finished"]) == (3, 3)


def test_a_row_no_better_than_a_baseline_says_so(rows):
    from evu_programs.experiment.report import belief_table, markdown_table

    evu_ = rows[1]
    worse = evu_.model_copy(update={"belief_verdict": "no better than last observation"})
    assert "(no better than last observation)" in markdown_table([worse])
    assert "**the model** (no better than last observation)" in belief_table([worse])


def test_the_plot_shows_whiskers_markers_and_na(rows, tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    import evu_programs.util.figures as figures
    from evu_programs.experiment.metrics import EvalRow
    from evu_programs.experiment.report import _plot

    drawn = []
    real_save = figures.save
    monkeypatch.setattr(
        figures, "save", lambda fig, path, dpi: drawn.append(fig) or real_save(fig, path, dpi)
    )
    failed = EvalRow(model="base", variant="react", decoding="none", episodes=2, errors=2)
    path = _plot(tmp_path, [*rows, failed])
    assert path == tmp_path / "results.png" and path.read_bytes()[:4] == b"\x89PNG"
    success, precision, recall = drawn[0].axes
    texts = [[t.get_text() for t in ax.texts] for ax in (success, precision, recall)]
    assert texts[0] == ["3/3", "3/3", "n/a (no finished episode)"]
    assert texts[1] == texts[2] == ["n/a (no belief stated)", "100%", "n/a (no belief stated)"]
    assert len(success.collections) >= 2  # a Wilson whisker per finished row
    for ax in (precision, recall):
        assert len(ax.lines) == len(BASELINES) + 1  # one marker per baseline (and the 100% line)
