"""Env-grounded annotation on the light env (fast): every variant in both modes, the belief format
and its parser, the checker's failures, and the refusals."""

from __future__ import annotations

import pytest

import evu_programs as evu
from evu_programs.envs.facts import AGENT, TASK, Fact, format_belief, parse_belief
from evu_programs.errors import EvuError, UnknownNameError
from evu_programs.export.grounded import FIELDS, belief_accuracy, check_episode, check_run
from evu_programs.export.grounded.filler import FILLER_FIELD
from evu_programs.program.variants import controls
from evu_programs.testing.lightenv import LIGHT_SPEC


@pytest.fixture(scope="module")
def tasks():
    return LIGHT_SPEC.tasks("seen")[:3]  # stash, fetch, examine


@pytest.fixture(scope="module")
def every_variant(tasks, tmp_path_factory):
    root = tmp_path_factory.mktemp("light_grounded")
    out = {}
    for variant in [*evu.variants(), *controls()]:  # the grid, then MEM1 and the filler control
        for mode in ("fused", "chained"):
            result = evu.annotate(variant, env=LIGHT_SPEC, tasks=tasks, mode=mode, annotator="env",
                                  out=root / f"{variant.replace('+', '_')}_{mode}")  # fmt: skip
            out[variant, mode] = {r.episode_id: r for r in result.kept}
    return out


def test_every_variant_and_mode_gets_the_same_shared_fields(every_variant, tasks):
    base = every_variant["react+evu", "fused"]
    assert sorted(base) == sorted(t.id for t in tasks)
    seen_fields = set()
    for (variant, mode), records in every_variant.items():
        assert sorted(records) == sorted(base), (variant, mode)  # every expert path kept
        fields = set(evu.get_variant(variant).fields) - {"action"}
        for eid, record in records.items():
            assert record.success
            for a, b in zip(base[eid].trajectory, record.trajectory, strict=True):
                assert a.action == b.action and b.parse_error is None
                assert set(b.fields) <= fields and all(v.strip() for v in b.fields.values())
                assert all(v != f"<{k}>" for k, v in b.fields.items())
                for name in set(a.fields) & set(b.fields):
                    assert a.fields[name] == b.fields[name], (variant, mode, eid, a.t, name)
            seen_fields |= {k for s in record.trajectory for k in s.fields}
    # every field the annotator writes was used and compared
    assert seen_fields == {*FIELDS, FILLER_FIELD}
    react, evu_ = every_variant["react", "fused"], every_variant["react+evu", "chained"]
    for eid in base:
        assert [s.fields["thought"] for s in react[eid].trajectory] == [
            s.fields["thought"] for s in evu_[eid].trajectory
        ]


def test_beliefs_of_every_variant_check_out(every_variant):
    for variant in ("react+evu", "react+dbi", "plan-and-act+obi"):
        records = list(every_variant[variant, "chained"].values())
        check = check_run(records, LIGHT_SPEC)
        assert check.stated > 0 and check.violations == [] and check.accuracy == 1.0


def test_a_false_belief_and_an_unseen_object_are_caught(every_variant, tasks):
    record = every_variant["react+dbi", "fused"][tasks[0].id]
    env = LIGHT_SPEC.make_env()
    env.reset(tasks[0])
    start = env._state
    elsewhere = next(o for o, w in start.where.items() if w not in (start.room, "inventory"))
    where = start.where[elsewhere]
    env.close()
    steps = list(record.trajectory)
    lie = f"at: {'garden' if start.room != 'garden' else 'hall'}; holding: nothing"
    steps[0] = steps[0].model_copy(update={"fields": {"belief_state": f"{lie}; {elsewhere}: in {where}"}})
    check = check_episode(LIGHT_SPEC, record.model_copy(update={"trajectory": steps}))
    reasons = {(v.t, v.reason, v.fact) for v in check.violations}
    assert (0, "false", lie.split("; ")[0]) in reasons
    assert (0, "unobserved", f"{elsewhere}: in {where}") in reasons
    assert check.stated - check.confirmed == 1 and check.unobserved == 1 and 0 < check.accuracy < 1
    assert belief_accuracy([record.model_copy(update={"trajectory": steps})], LIGHT_SPEC) == check.accuracy


def test_belief_text_round_trips_and_reads_free_text():
    facts = [
        Fact(AGENT, "at", "kitchen"),
        Fact(AGENT, "holding", "apple 1"),
        Fact("apple 1", "is", "hot"),
        Fact("fridge 1", "open", "closed"),
        Fact("lamp", "power", "on"),
        Fact("mug 2", "on", "table 1"),
        Fact(TASK, "done", "apple is hot"),
    ]
    text = format_belief(facts)
    assert text == (
        "at: kitchen; holding: apple 1; apple 1: hot; fridge 1: closed; lamp: on; mug 2: on table 1; "
        "done: apple is hot"
    )
    assert parse_belief(text) == (facts, [])
    free = "Location: Kitchen.\nInventory: nothing\nFridge 1: open, in the kitchen, not cold\nI think so"
    read, unread = parse_belief(free)
    assert read == [
        Fact(AGENT, "at", "kitchen"),
        Fact(AGENT, "holding", "nothing"),
        Fact("fridge 1", "open", "open"),
        Fact("fridge 1", "in", "kitchen"),
        Fact("fridge 1", "is", "not cold"),
    ]
    assert unread == ["I think so"]


def test_refusals(tasks, tmp_path):
    with pytest.raises(UnknownNameError, match="unknown annotator 'oracle'"):
        evu.annotate("react", env=LIGHT_SPEC, tasks=tasks, out=tmp_path / "a", annotator="oracle")
    with pytest.raises(EvuError, match="asks no LM"):
        evu.annotate(
            "react", env=LIGHT_SPEC, tasks=tasks, out=tmp_path / "b", annotator="env", model="openai/x"
        )

    class NoFacts(type(LIGHT_SPEC)):
        name = "light-copy"

    with pytest.raises(UnknownNameError, match="env with grounded facts 'light-copy'"):
        evu.annotate("react", env=NoFacts(), tasks=tasks, out=tmp_path / "c", annotator="env")
    assert not any((tmp_path / n).exists() for n in "abc")


def test_a_failed_action_is_contradicted_naming_what_differs(tasks):
    """Off the expert path: taking an object that is elsewhere is refused, and the verification
    of the next step says so, with the expectation and what is true instead."""
    from evu_programs.export.grounded import ENV_ANNOTATOR

    task = tasks[0]
    env = LIGHT_SPEC.make_env()
    env.reset(task)
    away = next(o for o, w in env._state.where.items() if w not in (env._state.room, "inventory"))
    expert = env.expert_actions(task)
    fields = ENV_ANNOTATOR.write(LIGHT_SPEC, env, task, [f"take {away}", *expert])
    env.close()
    assert fields[1]["expectation"] == f"After 'take {away}': holding: {away}"
    verdict = fields[1]["verification"]
    assert verdict.startswith(f"contradicted: expected holding: {away}, but the env said 'Nothing happens")
    assert verdict.endswith("instead holding: nothing")
    assert fields[2]["verification"].startswith("confirmed")
    assert fields[1]["belief_state"] == fields[0]["belief_state"]  # a refused action changes nothing


def test_parallel_workers_write_the_same_fields(every_variant, tasks, tmp_path):
    result = evu.annotate("plan-and-act+evu", env=LIGHT_SPEC, tasks=tasks, annotator="env", workers=3,
                          out=tmp_path / "parallel")  # fmt: skip
    alone = every_variant["plan-and-act+evu", "fused"]
    for record in result.kept:
        assert [s.fields for s in record.trajectory] == [
            s.fields for s in alone[record.episode_id].trajectory
        ]


def test_a_writer_that_saw_another_play_stops_the_episode(tasks):
    """A `FieldWriter` whose observations differ from the program's own play would annotate
    another state: the episode ends in an error (and `annotate` drops it)."""
    from evu_programs.export.grounded import NoLM
    from evu_programs.program.annotate import AnnotatingProgram, FieldWriter
    from evu_programs.runs.episode import play_episode

    class Elsewhere:
        name = "elsewhere"

        def write(self, spec, env, task, actions):
            return [{"observation": "You are in a different house.", "thought": "go"} for _ in actions]

    assert isinstance(Elsewhere(), FieldWriter)
    program = AnnotatingProgram.of(evu.build("react", env=LIGHT_SPEC), writer=Elsewhere())
    record = play_episode(program, tasks[0], NoLM(), "env")
    program.close()
    assert "answered differently when the elsewhere annotator played it" in record.error


def test_a_bare_location_or_holding_clause_is_read():
    """`at bed 1` (no colon, as a small trained model writes it) is the fact `at: bed 1`; a clause
    that only starts with those letters is not."""
    from evu_programs.envs.facts import AGENT, Fact, parse_belief

    facts, unread = parse_belief("at bed 1; holding mug 2; attic is warm; at: hall")
    assert facts == [Fact(AGENT, "at", "bed 1"), Fact(AGENT, "holding", "mug 2"), Fact(AGENT, "at", "hall")]
    assert unread == ["attic is warm"]
