"""Questions from ground truth on real ScienceWorld and generated ALFWorld states: the true
answers follow known actions (open, pick up, move) and agree with the engine's own text."""

from __future__ import annotations

import importlib.util
import json
import re

import pytest

from evu_programs.envs.scienceworld.spec import ScienceWorldSpec
from evu_programs.errors import EvuError, MissingDataError
from evu_programs.probing.questions import load_questions, questions_from_state
from evu_programs.probing.replay import replay_truth
from evu_programs.runs.store import read_episodes


def _answers(state, action="", limit=50):
    return {q.text: q.answer for q in questions_from_state(state, action, limit)}


def test_scienceworld_answers_follow_known_actions(sw_engine, sw_task):
    spec = ScienceWorldSpec()
    sw_engine.reset(sw_task)
    start = spec.world_state(sw_engine)
    assert start.location == "art studio" and start.inventory == ["orange"]
    first = _answers(start)
    assert first["Are you in the art studio?"] is True
    assert first["Is the large cupboard open?"] is False
    assert first["Is the bowl on the table?"] is True and first["Are you holding the bowl?"] is False

    assert "now open" in sw_engine.step("open large cupboard").observation
    assert _answers(spec.world_state(sw_engine), "open large cupboard")["Is the large cupboard open?"] is True

    sw_engine.step("pick up bowl")
    held = spec.world_state(sw_engine)
    assert "bowl" in sw_engine.engine.inventory() and "bowl" in held.inventory  # the engine's own text agrees
    after = _answers(held, "pick up bowl")
    assert after["Are you holding the bowl?"] is True and "Is the bowl on the table?" not in after

    sw_engine.step("go to hallway")
    moved = _answers(spec.world_state(sw_engine), "go to hallway")
    assert moved["Are you in the hallway?"] is True and moved.get("Are you in the art studio?") is not True
    assert moved["Are you holding the bowl?"] is True


def test_questions_put_the_action_first_and_balance_answers(sw_engine, sw_task):
    sw_engine.reset(sw_task)
    sw_engine.step("pick up bowl")
    questions = questions_from_state(ScienceWorldSpec().world_state(sw_engine), "pick up bowl", limit=4)
    assert questions[0].subject == "bowl" and questions[0].text == "Are you holding the bowl?"
    assert {q.answer for q in questions} == {True, False}
    for q in questions:
        assert q.fact and q.kind in ("location", "held", "open", "on", "placement", "property")


def test_replay_reads_the_state_each_recorded_step_faced(sw_spec, scripted_runs, sw_engine):
    (record,) = read_episodes(scripted_runs[("react", "fused")] / "episodes.jsonl")
    truths = replay_truth(sw_spec, sw_engine, record, [0, 1, 3])
    assert all(t.faithful for t in truths.values())
    assert "bowl" not in truths[0].state.inventory  # before the first pick-up
    assert "bowl" in truths[1].state.inventory  # o_1 reported it: the repeat at t=1 neglects that
    assert truths[3].state.location == "art studio"  # the move to narnia failed
    assert "look around" in truths[3].valid_actions


def test_replay_marks_a_record_that_does_not_match(sw_spec, scripted_runs, sw_engine):
    (record,) = read_episodes(scripted_runs[("react", "fused")] / "episodes.jsonl")
    record.trajectory[0].observation = "something else happened"
    truths = replay_truth(sw_spec, sw_engine, record, [0, 2])
    assert truths[0].faithful and not truths[2].faithful


def test_user_questions_file(tmp_path):
    path = tmp_path / "q.json"
    path.write_text(
        json.dumps([{"text": "Is the sky blue?", "answer": True, "fact": "it is", "subject": "sky"}])
    )
    (q,) = load_questions(path)
    assert q.kind == "user" and q.y == 1 and q.episode_id is None
    path.write_text(json.dumps({"text": "not a list"}))
    with pytest.raises(EvuError, match="JSON list"):
        load_questions(path)
    with pytest.raises(MissingDataError):
        load_questions(tmp_path / "none.json")


# -- ALFWorld, on games generated in this session ------------------------------------------
alfworld = pytest.mark.skipif(importlib.util.find_spec("alfworld") is None, reason="needs the alfworld extra")


@pytest.fixture(scope="module")
def alfworld_env(tmp_path_factory):
    from evu_programs.envs.alfworld import SPEC, generate_games

    root = tmp_path_factory.mktemp("alfworld_data")
    generate_games(root, per_type=1, seed=11, split="train")
    mp = pytest.MonkeyPatch()
    mp.setenv("ALFWORLD_DATA", str(root))
    env = SPEC.make_env()
    yield SPEC, {t.task_type: t for t in SPEC.tasks("train")}, env
    env.close()
    mp.undo()


@alfworld
def test_alfworld_answers_follow_the_expert(alfworld_env):
    spec, tasks, env = alfworld_env
    task = tasks["pick_heat_then_place_in_recep"]
    env.reset(task)
    plan = env.expert_actions(task)
    start = spec.world_state(env)
    assert start.location is None and start.inventory == []  # the middle of the room
    fridge = next(a.removeprefix("open ") for a in plan if a.startswith("open "))
    target = next(a.split(" ")[1] + " " + a.split(" ")[2] for a in plan if a.startswith("take "))
    assert _answers(start)[f"Is the {fridge} open?"] is False
    for action in plan:
        env.step(action)
        state = spec.world_state(env)
        answers = _answers(state, action)
        if action.startswith("go to "):
            assert answers[f"Are you at the {action[6:]}?"] is True and state.location == action[6:]
        if action.startswith("open "):
            assert answers[f"Is the {fridge} open?"] is True
        if action.startswith("take "):
            assert answers[f"Are you holding the {target}?"] is True
            assert f"you pick up the {target}" in env._state.feedback.lower()
        if action.startswith("heat "):
            assert answers[f"Is the {target} hot?"] is True
    assert answers[f"Are you holding the {target}?"] is False  # finally put down where the goal wants it
    assert answers[f"Is the {target} in the {plan[-1].rsplit(' to ', 1)[1]}?"] is True


@alfworld
def test_alfworld_clean_property(alfworld_env):
    spec, tasks, env = alfworld_env
    task = tasks["pick_clean_then_place_in_recep"]
    env.reset(task)
    for action in env.expert_actions(task):
        env.step(action)
        if action.startswith("clean "):
            thing = " ".join(action.split()[1:3])
            assert _answers(spec.world_state(env), action)[f"Is the {thing} clean?"] is True
            return
    pytest.fail("the expert plan never cleaned anything")


# -- VirtualHome ----------------------------------------------------------------------------
@pytest.mark.skipif(
    importlib.util.find_spec("virtualhome_eval") is None, reason="needs the virtualhome extra"
)
def test_virtualhome_answers_follow_the_gold_program():
    from evu_programs.envs.virtualhome import SPEC

    env = SPEC.make_env(goals="derived")  # file628_2 has no annotated goal
    env.reset(SPEC.task("file628_2"))  # Drink: walk to the cupboard, open it, take a glass, ...
    answers = {}
    for action in ["walk to dining room", "walk to cupboard", "open cupboard", "grab water glass"]:
        assert env.step(action).valid
        state = SPEC.world_state(env)
        answers[action] = _answers(state, action)
    assert answers["walk to dining room"]["Are you in the dining room?"] is True
    assert answers["walk to cupboard"]["Is the cupboard open?"] is False
    assert answers["open cupboard"]["Is the cupboard open?"] is True
    assert answers["grab water glass"]["Are you holding the water glass?"] is True
    assert state.inventory == ["water glass"]
    assert not any(re.search(r"the (wall|floor) \d", q) for a in answers.values() for q in a)
    env.close()
