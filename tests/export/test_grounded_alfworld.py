"""Env-grounded annotation on generated ALFWorld games: true, observed beliefs; shared fields equal
across variants; no LM call; the checker catches a false or unobserved belief; the CLI option."""

from __future__ import annotations

import json
import os

import pytest

import evu_programs as evu
from evu_programs.export.grounded import FIELDS, check_episode, check_run, parse_belief
from tests.helpers import evu as evu_process

pytestmark = pytest.mark.alfworld

SHARED_VARIANTS = ("react", "react+evu", "plan-and-act+obi", "nothinking+vagen", "react+reflact",
                   "react+multi-reflection")  # fmt: skip


@pytest.fixture(scope="module")
def games(tmp_path_factory):
    """One generated game of each of the six task types; ALFWORLD_DATA points at them."""
    pytest.importorskip("alfworld")
    from evu_programs.envs.alfworld import TASK_TYPES, generate_games

    root = tmp_path_factory.mktemp("alfworld")
    generate_games(root / "games", per_type=1, seed=11, split="train", task_types=list(TASK_TYPES))
    old = os.environ.get("ALFWORLD_DATA")
    os.environ["ALFWORLD_DATA"] = str(root / "games")
    try:
        tasks = evu.get_spec("alfworld").tasks("train")
        assert len(tasks) == len(TASK_TYPES)
        yield root, tasks
    finally:
        if old is None:
            os.environ.pop("ALFWORLD_DATA", None)
        else:
            os.environ["ALFWORLD_DATA"] = old


@pytest.fixture(scope="module")
def annotated(games):
    """react+evu annotated by the env on the six games, the other variants on three (fused)."""
    root, tasks = games
    return {
        v: evu.annotate(
            v,
            env="alfworld",
            tasks=tasks if v == "react+evu" else tasks[:3],
            out=root / v.replace("+", "_"),
            annotator="env",
        )  # fmt: skip
        for v in SHARED_VARIANTS
    }


def test_env_annotation_is_true_observed_and_complete(annotated, games):
    _, tasks = games
    result = annotated["react+evu"]
    assert [r.episode_id for r in result.kept] == [t.id for t in tasks] and result.dropped == {}
    notes = json.loads((result.out / "annotation.json").read_text())
    assert notes["annotator"] == "env" and notes["steps_missing_fields"] == 0
    manifest = json.loads((result.out / "manifest.json").read_text())
    assert manifest["model"] == "env"
    for record in result.kept:
        assert record.success and record.prompt_tokens == 0
        for step in record.trajectory:
            assert set(step.fields) == {"expectation", "verification", "belief_state", "thought"}
            for name, text in step.fields.items():
                assert text.strip() and text != f"<{name}>" and "none yet" not in text
            assert [c.origin for c in step.calls] == ["expert"]  # no LM was asked anything
            assert step.calls[0].model == "env"
            facts, unread = parse_belief(step.fields["belief_state"])
            assert facts and not unread
            assert step.fields["verification"].startswith(("confirmed", "contradicted"))
    check = check_run(result.out)
    assert check.episodes == len(tasks) and check.steps == sum(r.steps for r in result.kept)
    assert check.stated > 3 * check.steps  # location, hands and objects, not a token belief
    assert check.violations == [] and check.confirmed == check.stated and check.unobserved == 0
    assert check.accuracy == 1.0


def test_a_belief_names_only_what_the_agent_has_perceived(annotated):
    """At the first step nothing has been perceived yet (the agent stands in the middle of the
    room); a receptacle's contents appear once it was visited (and opened, if it has a door)."""
    for record in annotated["react+evu"].kept:
        assert record.trajectory[0].fields["belief_state"] == "holding: nothing"
        for before, step in zip(record.trajectory, record.trajectory[1:], strict=False):
            named = {f.subject for f in parse_belief(step.fields["belief_state"])[0]}
            if before.action.startswith("go to "):
                place = before.action[len("go to ") :]
                assert f"at: {place}" in step.fields["belief_state"]
                if "is closed" in before.observation:  # its contents are hidden
                    facts = parse_belief(step.fields["belief_state"])[0]
                    inside = [f for f in facts if f.key in ("in", "on") and f.value == place]
                    assert inside == [] and place in named


def test_shared_fields_are_byte_identical_across_variants(annotated):
    by_variant = {v: {r.episode_id: r for r in res.kept} for v, res in annotated.items()}
    compared = 0
    for a in SHARED_VARIANTS:
        for b in SHARED_VARIANTS:
            if a >= b:
                continue
            for eid in set(by_variant[a]) & set(by_variant[b]):
                ra, rb = by_variant[a][eid], by_variant[b][eid]
                assert [s.action for s in ra.trajectory] == [s.action for s in rb.trajectory]
                for sa, sb in zip(ra.trajectory, rb.trajectory, strict=True):
                    for name in set(sa.fields) & set(sb.fields):
                        assert sa.fields[name] == sb.fields[name], (a, b, eid, sa.t, name)
                        compared += 1
    assert compared > 0
    react, evu_ = by_variant["react"], by_variant["react+evu"]
    for eid in react:  # the requirement, spelled out: ReAct's thought is EVU's thought
        assert [s.fields["thought"] for s in react[eid].trajectory] == [
            s.fields["thought"] for s in evu_[eid].trajectory
        ]
    for res in annotated.values():
        for record in res.kept:
            for step in record.trajectory:
                assert all(v.strip() and v != f"<{k}>" for k, v in step.fields.items())
                assert set(step.fields) <= set(FIELDS)
    plan = by_variant["plan-and-act+obi"]
    for record in plan.values():
        assert record.trajectory[0].fields["plan"].startswith("1. ")
        assert "plan" not in record.trajectory[1].fields


def test_env_annotation_exports_as_the_program_would_send_it(annotated, tmp_path):
    from evu_programs.prompting.parsing import parse_labelled

    result = annotated["react+evu"]
    exported = evu.export(result.out, "messages", out=tmp_path / "sft.jsonl")
    steps = [s for r in result.kept for s in r.trajectory]
    rows = [json.loads(line) for line in exported.path.read_text().splitlines()]
    assert exported.samples == len(steps) == len(rows) and "annotation" not in exported.dropped
    names = ["expectation", "verification", "belief_state", "thought", "action"]
    for row, step in zip(rows, steps, strict=True):
        assert row["messages"][:-1] == step.calls[0].messages
        values, _ = parse_labelled(row["messages"][-1]["content"], names)
        assert values == {**step.fields, "action": step.action}


def test_the_checker_catches_a_false_and_an_unobserved_belief(annotated, games):
    record = annotated["react+evu"].kept[0]
    spec = evu.get_spec("alfworld")
    last = record.trajectory[-1]
    true_text = last.fields["belief_state"]
    at = next(f for f in parse_belief(true_text)[0] if f.key == "at")
    lie = f"at: {at.value} 9; {true_text.split('; ', 1)[1]}"  # a place that does not exist
    # a true fact about an object the agent never perceived (some receptacle's unseen content)
    from evu_programs.export.grounded import env_facts

    env = spec.make_env()
    try:
        env.reset(record.task)
        truth = env_facts(spec).truth(env)
    finally:
        env.close()
    unseen = next(o for o in truth.objects if o.parent and o.name not in true_text)
    first = record.trajectory[0]
    steps = list(record.trajectory)
    steps[0] = first.model_copy(update={"fields": {**first.fields, "belief_state": f"holding: nothing; "
                                                   f"{unseen.name}: in {unseen.parent}"}})  # fmt: skip
    steps[-1] = last.model_copy(update={"fields": {**last.fields, "belief_state": lie}})
    check = check_episode(spec, record.model_copy(update={"trajectory": steps}))
    reasons = {(v.t, v.reason, v.fact) for v in check.violations}
    assert (len(steps) - 1, "false", f"at: {at.value} 9") in reasons
    assert (0, "unobserved", f"{unseen.name}: in {unseen.parent}") in reasons
    assert check.unobserved == 1 and check.confirmed == check.stated - 1 and check.accuracy < 1.0


def _evu(*args: str):
    return evu_process(*args, env={"HF_HUB_OFFLINE": "1"}, timeout=600)


def test_cli_annotator_option(games, tmp_path):
    _, tasks = games
    out = tmp_path / "cli"
    done = _evu("annotate", "--env", "alfworld", "--variant", "react+dbi", "--annotator", "env",
                "--limit", "2", "--out", str(out))  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "2 annotated episodes kept (env annotator)" in done.stdout
    assert json.loads((out / "annotation.json").read_text())["annotator"] == "env"
    assert check_run(out).accuracy == 1.0
    bad = _evu("annotate", "--env", "alfworld", "--annotator", "oracle", "--out", str(tmp_path / "x"))
    assert bad.returncode != 0 and "unknown annotator 'oracle'" in bad.stderr
    assert "Traceback" not in bad.stderr and not (tmp_path / "x").exists()
    with_model = _evu("annotate", "--env", "alfworld", "--annotator", "env", "--model", "openai/x",
                      "--out", str(tmp_path / "y"))  # fmt: skip
    assert with_model.returncode != 0 and "asks no LM" in with_model.stderr


def test_taking_from_a_closed_receptacle_is_contradicted(games):
    """The expert path without its `open R`: the take from the closed receptacle is refused, and
    the next step's verification names the expectation, the engine's answer and what holds instead."""
    from evu_programs.export.grounded import ENV_ANNOTATOR

    _, tasks = games
    spec = evu.get_spec("alfworld")
    env = spec.make_env()
    try:
        for task in tasks:
            path = env.expert_actions(task)
            opened = [i for i, a in enumerate(path) if a.startswith("open ")]
            if opened and path[opened[0] + 1].startswith("take "):
                break
        else:
            pytest.fail("no generated game opens a receptacle and takes from it")
        i = opened[0]
        fields = ENV_ANNOTATOR.write(spec, env, task, [*path[:i], path[i + 1], "look"])
    finally:
        env.close()
    taken, place = path[i + 1][len("take ") :].split(" from ")
    assert f"{place}: closed" in fields[i]["belief_state"]  # it was seen closed on arrival
    verdict = fields[i + 1]["verification"]
    assert verdict.startswith(f"contradicted: expected holding: {taken}, but the env said 'Nothing happens.'")
    assert verdict.endswith("instead holding: nothing")
    assert fields[i + 1]["belief_state"] == fields[i]["belief_state"]


def test_beliefs_are_said_and_do_not_see_the_future(games):
    """Each belief states only what the observations so far said (a lamp seen on a table has
    no on/off until it is switched, though the game has it off); cutting a path after step t
    changes no field of steps 0..t but the plan; thoughts name no plan and no expected effect."""
    from evu_programs.envs.facts import Fact
    from evu_programs.export.grounded import ENV_ANNOTATOR, env_facts
    from evu_programs.export.grounded.tracker import walk
    from tests.export.test_grounded_text_only import (
        assert_cut_changes_nothing,
        assert_said_so_far,
        assert_thoughts_look_ahead_nowhere,
    )

    _, tasks = games
    spec = evu.get_spec("alfworld")
    facts = env_facts(spec)
    env = spec.make_env()
    switched = 0
    try:
        for task in tasks:
            actions = env.expert_actions(task)
            moments = walk(facts, env, task, actions)
            assert assert_said_so_far(moments, ENV_ANNOTATOR.write(spec, env, task, actions)) > len(actions)
            assert_cut_changes_nothing(spec, env, task, actions, (2, len(actions) // 2))
            assert_thoughts_look_ahead_nowhere(spec, env, task, actions)
            for t, action in enumerate(actions[: len(moments) - 1]):
                if action.startswith("use "):
                    lamp = action[len("use ") :]
                    said = [f for f in moments[t].belief if f.subject == lamp]
                    assert next(o for o in moments[t].truth.objects if o.name == lamp).on is False
                    assert said and all(f.key != "power" for f in said)  # seen, its switch unsaid
                    assert Fact(lamp, "power", "on") in moments[t + 1].belief  # 'You turn on the ...'
                    switched += 1
    finally:
        env.close()
    assert switched >= 1  # the look-at-in-light game switches a lamp
