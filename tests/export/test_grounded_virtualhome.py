"""Env-grounded annotation on VirtualHome gold programs: true, observed beliefs checked by replay,
the same shared fields across variants, and a belief that names an unseen object is caught."""

from __future__ import annotations

import pytest

import evu_programs as evu
from evu_programs.export.grounded import check_episode, check_run, parse_belief

pytestmark = pytest.mark.virtualhome


@pytest.fixture(scope="module")
def annotated(tmp_path_factory):
    pytest.importorskip("virtualhome_eval")
    root = tmp_path_factory.mktemp("vh_grounded")
    tasks = evu.get_spec("virtualhome").tasks("train")[:2]
    runs = {
        v: evu.annotate(v, env="virtualhome", tasks=tasks, out=root / v.replace("+", "_"), annotator="env")
        for v in ("react+evu", "react", "nothinking+vagen", "react+reflact")
    }
    return tasks, runs


def test_gold_programs_annotate_with_true_observed_beliefs(annotated):
    tasks, runs = annotated
    result = runs["react+evu"]
    assert [r.episode_id for r in result.kept] == [t.id for t in tasks] and result.dropped == {}
    for record in result.kept:
        assert record.success
        for step in record.trajectory:
            assert all(v.strip() and v != f"<{k}>" for k, v in step.fields.items())
            assert [c.origin for c in step.calls] == ["expert"]
            facts, unread = parse_belief(step.fields["belief_state"])
            assert unread == [] and any(f.key == "at" for f in facts)
    check = check_run(result.out)
    assert check.steps == sum(r.steps for r in result.kept) and check.stated > 3 * check.steps
    assert check.violations == [] and check.accuracy == 1.0 and check.unobserved == 0
    # the agent starts in another room: nothing of the home office is believed before it goes there
    first = result.kept[0].trajectory[0]
    assert "home office" not in first.fields["belief_state"].replace("at: home office", "")


def test_shared_fields_are_byte_identical(annotated):
    _, runs = annotated
    base = {r.episode_id: r for r in runs["react+evu"].kept}
    compared = 0
    for variant, result in runs.items():
        for record in result.kept:
            for a, b in zip(base[record.episode_id].trajectory, record.trajectory, strict=True):
                for name in set(a.fields) & set(b.fields):
                    assert a.fields[name] == b.fields[name], (variant, a.t, name)
                    compared += 1
    assert compared > 0
    vagen = runs["nothinking+vagen"].kept[0].trajectory[0].fields
    assert (
        vagen["current_state"]
        == base[runs["nothinking+vagen"].kept[0].episode_id].trajectory[0].fields["belief_state"]
    )


def test_a_belief_about_an_unseen_room_is_unobserved(annotated):
    """Facts about the home office at the first step (the agent is elsewhere) are true but not
    observed; a wrong switch state is false."""
    _, runs = annotated
    record = runs["react+evu"].kept[0]
    spec = evu.get_spec("virtualhome")
    last = record.trajectory[-1]
    on = next(f for f in parse_belief(last.fields["belief_state"])[0] if f.key == "power" and f.value == "on")
    first = record.trajectory[0]
    steps = list(record.trajectory)
    steps[0] = first.model_copy(
        update={"fields": {**first.fields, "belief_state": f"{on.subject}: in home office"}}
    )
    steps[-1] = last.model_copy(update={"fields": {**last.fields, "belief_state": f"{on.subject}: off"}})
    check = check_episode(spec, record.model_copy(update={"trajectory": steps}))
    reasons = {(v.t, v.fact, v.reason) for v in check.violations}
    assert (0, f"{on.subject}: in home office", "unobserved") in reasons
    assert (len(steps) - 1, f"{on.subject}: off", "false") in reasons
    assert check.unobserved == 1 and check.stated - check.confirmed == 1


def test_beliefs_are_said_and_do_not_see_the_future(annotated):
    """Each belief states only what the observations so far said (an object's state words in
    brackets, a change sentence; a kind listed as `6 × drawing (e.g. drawing 4)` names only
    drawing 4); cutting a path after step t changes no field of steps 0..t but the plan."""
    from evu_programs.export.grounded import ENV_ANNOTATOR, env_facts
    from evu_programs.export.grounded.tracker import walk
    from tests.export.test_grounded_text_only import (
        assert_cut_changes_nothing,
        assert_said_so_far,
        assert_thoughts_look_ahead_nowhere,
    )

    tasks, _ = annotated
    spec = evu.get_spec("virtualhome")
    facts = env_facts(spec)
    env = spec.make_env()
    try:
        for task in tasks:
            actions = env.expert_actions(task)
            moments = walk(facts, env, task, actions)
            assert assert_said_so_far(moments, ENV_ANNOTATOR.write(spec, env, task, actions)) > len(actions)
            assert_cut_changes_nothing(spec, env, task, actions, (1, 3, len(actions) - 1))
            assert_thoughts_look_ahead_nowhere(spec, env, task, actions)
            for m in moments:  # only what a listing names is perceived
                assert all(any(n in x.observation.lower() for x in moments[: m.t + 1]) for n in m.seen)
    finally:
        env.close()
