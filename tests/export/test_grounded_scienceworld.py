"""Env-grounded annotation on ScienceWorld gold paths (the `easy` simplification, as paper runs):
true, observed beliefs; the same shared fields in every variant and mode; belief accuracy of an
ordinary run with a belief that is half wrong."""

from __future__ import annotations

import json

import pytest

import evu_programs as evu
from evu_programs.export.grounded import belief_accuracy, check_run, parse_belief
from evu_programs.testing.scripted import ScriptedLM, gold_responder

SHORT = ("find-non-living-thing", "lifespan-longest-lived")  # gold paths of 5 steps


@pytest.fixture(scope="module")
def sw_tasks(sw_spec):
    return [next(t for t in sw_spec.tasks("train") if t.name == n) for n in SHORT]


@pytest.fixture(scope="module")
def annotated(sw_spec, sw_tasks, tmp_path_factory):
    root = tmp_path_factory.mktemp("sw_grounded")
    runs = {}
    for variant, mode in (("react+evu", "fused"), ("react", "fused"), ("react+obi", "fused"),
                          ("plan-and-act+evu", "chained")):  # fmt: skip
        out = root / f"{variant.replace('+', '_')}_{mode}"
        runs[variant, mode] = evu.annotate(variant, env=sw_spec, tasks=sw_tasks, mode=mode, out=out,
                                           annotator="env", cache_dir=root / "cache")  # fmt: skip
    return runs


def test_gold_paths_annotate_with_true_observed_beliefs(annotated, sw_spec, sw_tasks):
    result = annotated["react+evu", "fused"]
    assert [r.episode_id for r in result.kept] == [t.id for t in sw_tasks] and result.dropped == {}
    assert json.loads((result.out / "annotation.json").read_text())["annotator"] == "env"
    for record in result.kept:
        assert record.success and record.score == 100
        assert record.trajectory[0].fields["belief_state"].startswith("at: hallway")
        for step in record.trajectory:
            assert all(v.strip() and v != f"<{k}>" for k, v in step.fields.items())
            assert [c.origin for c in step.calls] == ["expert"]
            assert parse_belief(step.fields["belief_state"])[1] == []
    check = check_run(result.out, sw_spec)
    assert check.steps == sum(r.steps for r in result.kept) and check.stated >= check.steps
    assert check.violations == [] and check.accuracy == 1.0 and check.unobserved == 0
    # the starting inventory (an orange) is never named, so no step claims to know the hands
    assert not any("holding" in s.fields["belief_state"] for r in result.kept for s in r.trajectory)
    # after the kitchen's 'look around' the goal's red box is believed where the text put it; the
    # cupboard only once the agent has acted on it (not because the expert path will use it)
    found = result.kept[0].trajectory
    after_look = next(s for prev, s in zip(found, found[1:], strict=False) if prev.action == "look around")
    belief = after_look.fields["belief_state"]
    assert belief == "at: kitchen; red box: in kitchen" and after_look.action == "focus on cupboard"
    last = found[-1].fields["belief_state"]
    assert "cupboard: in kitchen, closed" in last  # 'The cupboard door is closed.', said by the look
    assert "done: focus on a non-living thing" in last  # the engine's subgoal
    assert all("of the plan" not in s.fields["thought"] for s in found)


def test_shared_fields_are_the_same_in_every_variant_and_mode(annotated):
    runs = {key: {r.episode_id: r for r in res.kept} for key, res in annotated.items()}
    base = runs["react+evu", "fused"]
    compared = 0
    for key, records in runs.items():
        for eid, record in records.items():
            for a, b in zip(base[eid].trajectory, record.trajectory, strict=True):
                assert a.action == b.action
                for name in set(a.fields) & set(b.fields):
                    assert a.fields[name] == b.fields[name], (key, eid, a.t, name)
                    compared += 1
    assert compared > 4 * sum(len(r.trajectory) for r in base.values())
    chained = runs["plan-and-act+evu", "chained"]
    assert all(r.trajectory[0].fields["plan"].startswith("1. ") for r in chained.values())


def test_belief_accuracy_of_an_ordinary_run(sw_spec, sw_tasks, tmp_path):
    """A model run whose belief says one true thing and one false thing at every step: half of
    the stated facts are confirmed, and each false one is named."""
    task = sw_tasks[0]
    env = sw_spec.make_env()
    gold = env.expert_actions(task)
    said = "picture: in hallway; picture: in kitchen"  # the first observation shows it in the hallway
    lm = ScriptedLM(gold_responder(gold, filler=lambda n: said if n == "belief_state" else "ok"))
    result = evu.run("react+dbi", env=sw_spec, tasks=[task], out=tmp_path / "run", model=lm,
                     cache_dir=tmp_path / "cache")  # fmt: skip
    (record,) = result.records
    check = check_run(tmp_path / "run", sw_spec)
    assert check.steps == record.steps and check.stated == 2 * record.steps
    assert check.confirmed == record.steps and check.unobserved == 0
    assert {(v.fact, v.reason) for v in check.violations} == {("picture: in kitchen", "false")}
    assert belief_accuracy(tmp_path / "run", sw_spec) == 0.5
    assert belief_accuracy(result.records, sw_spec) == 0.5
    react = evu.run("react", env=sw_spec, tasks=[task], out=tmp_path / "react",
                    model=ScriptedLM(gold_responder(gold)), cache_dir=tmp_path / "cache")  # fmt: skip
    assert react.records[0].success and belief_accuracy(tmp_path / "react", sw_spec) is None
