"""VirtualHome on the simulator and programs of virtualhome-eval: tasks, splits, names, goals, agents."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import dspy
import pytest

import evu_programs as evu
from evu_programs.envs.base import TextEnv
from evu_programs.envs.virtualhome import INSTALL_HINT, SPEC, dataset
from evu_programs.envs.virtualhome.actions import VERBS, parse_action
from evu_programs.envs.virtualhome.env import VirtualHomeEnv, scene
from evu_programs.envs.virtualhome.goals import GoalChecker
from evu_programs.envs.virtualhome.graph import Snapshot
from evu_programs.errors import MissingDependencyError
from evu_programs.testing.scripted import ScriptedLM, gold_responder

pytestmark = [
    pytest.mark.virtualhome,
    pytest.mark.skipif(
        importlib.util.find_spec("virtualhome_eval") is None and not os.environ.get("CI"),
        reason="needs the virtualhome extra",
    ),
]

REPO = Path(__file__).resolve().parents[2]
DRINK = "file628_2"  # Drink: walk to the cupboard, open it, take a glass, pour water, drink, put it back
WATCH_TV = "file1057_1"  # Watch TV (annotated): sit on the couch, switch the TV on, turn to it, watch it
SAMPLE = 24  # gold programs replayed here; benchmarks/virtualhome_gold.py replays all 518
DEFAULT_SPLITS = ("train", "seen", "unseen")


@pytest.fixture()
def env():
    environment = SPEC.make_env()
    yield environment
    environment.close()


@pytest.fixture()
def derived_env():
    """DRINK has no annotated goal (split unannotated): its tests play the derived goals."""
    environment = SPEC.make_env(goals="derived")
    yield environment
    environment.close()


def _sample() -> list:
    every = [t for split in DEFAULT_SPLITS for t in SPEC.tasks(split)]
    step = len(every) // SAMPLE
    return sorted(every, key=lambda t: t.id)[::step][:SAMPLE]


def _play(environment, task, actions):
    environment.reset(task)
    result = None
    for action in actions:
        result = environment.step(action)
        if result.done:
            break
    return result


# -- packaging ---------------------------------------------------------------------------------
def test_import_does_not_load_the_simulator():
    code = (
        "import sys, evu_programs.envs.virtualhome as vh; vh.SPEC.action_templates(); "
        "print(any(m.startswith('virtualhome_eval') for m in sys.modules))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    assert done.stdout.strip() == "False"


def _without_extra(code: str) -> subprocess.CompletedProcess:
    hide = "import sys; sys.modules['virtualhome_eval'] = None\n"  # import and find_spec now fail
    env = {**os.environ, "LITELLM_LOCAL_MODEL_COST_MAP": "True"}
    return subprocess.run(
        [sys.executable, "-c", hide + code], capture_output=True, text=True, cwd=REPO, env=env
    )


def test_missing_extra_gives_the_install_command():
    code = (
        "from evu_programs.envs.virtualhome import SPEC\n"
        "from evu_programs.errors import MissingDependencyError\n"
        "for call in (SPEC.make_env, lambda: SPEC.tasks('train')):\n"
        "    try:\n        call()\n    except MissingDependencyError as exc:\n        print(exc)\n"
    )
    done = _without_extra(code)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == [INSTALL_HINT, INSTALL_HINT]
    assert INSTALL_HINT == 'virtualhome-eval is not installed; run: pip install -e ".[virtualhome]"'


def test_missing_extra_cli_exits_2_with_one_line(tmp_path):
    code = (
        "import sys\nfrom evu_programs.cli.app import app\n"
        f"sys.argv = ['evu', 'run', '--env', 'virtualhome', '--split', 'train', '--out', {str(tmp_path)!r}]\n"
        "app()\n"
    )
    done = _without_extra(code)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [f"evu: error: {INSTALL_HINT}"]


def test_missing_extra_in_process(monkeypatch):
    from evu_programs.envs.virtualhome import sim

    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None)
    sim.load_sim.cache_clear()
    try:
        with pytest.raises(MissingDependencyError) as caught:
            VirtualHomeEnv()
        assert str(caught.value) == INSTALL_HINT
    finally:
        monkeypatch.undo()
        sim.load_sim.cache_clear()


# -- tasks and splits ----------------------------------------------------------------------------
def test_one_task_per_program_and_the_goal_text():
    tasks = [t for split in SPEC.splits for t in SPEC.tasks(split)]
    assert len(tasks) == len(dataset.programs()) == 518
    assert len({t.id for t in tasks}) == 518
    task = SPEC.task(DRINK)
    program = dataset.program(DRINK)
    assert task.goal == f"{program.title}: {program.description}"
    assert task.task_type == "Drink" and task.max_steps == 40 and task.data["program"].endswith(DRINK)
    assert all("(1." not in line for line in program.lines)  # `(1.229)` rewritten to `(229)`
    assert "[OPEN] <cupboard> (229)" in program.lines


def test_splits_are_deterministic_disjoint_and_follow_the_rule():
    first = {s: [t.id for t in SPEC.tasks(s)] for s in SPEC.splits}
    again = {s: [t.id for t in SPEC.tasks(s)] for s in SPEC.splits}
    assert first == again
    ids = [i for s in SPEC.splits for i in first[s]]
    assert len(ids) == len(set(ids)) == 518
    assert SPEC.splits == ("train", "seen", "unseen", "unannotated")
    titles = {s: {t.task_type for t in SPEC.tasks(s)} for s in DEFAULT_SPLITS}
    assert not titles["unseen"] & (titles["train"] | titles["seen"])  # unseen titles never trained on
    assert titles["seen"] <= titles["train"]  # seen titles all appear in train
    assert all(dataset.held_out_title(t) for t in titles["unseen"])
    assert not any(dataset.held_out_title(t) for t in titles["train"])
    for title in titles["train"]:  # every 5th annotated program of a title is held out as seen
        group = sorted(
            (p for p in dataset.programs() if p.title == title and dataset.annotated(p.locator)),
            key=lambda p: p.sort_key,
        )
        expected = {f"virtualhome/{p.stem}" for k, p in enumerate(group, start=1) if k % 5 == 0}
        assert {i for i in first["seen"] if SPEC.task(i.split("/")[1]).task_type == title} == expected
    assert all(t.split == s for s in SPEC.splits for t in SPEC.tasks(s))


def test_split_file(tmp_path):
    listed = tmp_path / "mine.json"
    listed.write_text('["file628_2", ["virtualhome/file17_1", 0]]')
    assert [t.name for t in SPEC.tasks("", listed)] == ["file628_2", "file17_1"]


# -- actions, names and observations -------------------------------------------------------------
def test_templates_come_from_the_action_table():
    templates = [a.template for a in SPEC.action_templates()]
    assert templates == [v.template for v in VERBS]
    for needed in (
        "walk to OBJ",
        "put OBJ on OBJ",
        "put OBJ in OBJ",
        "pour OBJ into OBJ",
        "switch on OBJ",
        "plug out OBJ",
        "stand up",
        "wake up",
        "turn to OBJ",
        "release OBJ",
        "type on OBJ",
    ):
        assert needed in templates
    # every simulator action named by the table exists in the installed simulator
    from evu_programs.envs.virtualhome.sim import load_sim

    members = load_sim().scripts.Action.__members__
    assert all(s in members for v in VERBS for s in [v.script, *v.also.values()] if s)
    text = evu.build("react", env="virtualhome").instructions
    assert all(t in text for t in templates)


def test_parse_reads_two_object_commands():
    [reading] = parse_action("Put the mug in the kitchen cabinet.")
    assert (reading.script, reading.objects) == ("PUTIN", ("mug", "kitchen cabinet"))
    assert parse_action("take off shirt")[0].script == "PUTOFF"
    assert parse_action("dance wildly") == []


def test_name_resolution(derived_env):
    env = derived_env
    start = env.reset(SPEC.task(DRINK))
    assert "You are in the home office" in start.observation and "You hold: nothing" in start.observation
    ep = env._episode
    namer = ep.scene.namer
    [cupboard] = namer.candidates("the Cupboard")
    assert namer.class_of[cupboard] == "cupboard" and namer.label(cupboard) == "cupboard"
    tables = namer.candidates("table")
    assert (
        len(tables) == 3
        and namer.candidates("table 2") == [tables[1]]
        and namer.label(tables[1]) == "table 2"
    )
    assert namer.candidates("fridge") == namer.candidates("freezer") != []
    # a room-qualified everyday name: the table of the dining room (which serves as the kitchen)
    kitchen_table = namer.resolve("kitchen table", ep.rank, ep.now.room_of)
    assert (
        namer.class_of[kitchen_table] == "table"
        and namer.label(ep.now.room_of(kitchen_table)) == "dining room"
    )
    result = env.step("walk to the kitchen table")
    assert result.valid and result.info["script"] == f"[WALK] <table> ({kitchen_table})"
    assert "You are now in the dining room." in result.observation
    assert f"Next to you: {namer.label(kitchen_table)}" in result.observation
    # a bare name means the nearest instance: the table next to the agent, not the lowest id
    assert kitchen_table != min(tables) and namer.resolve("table", ep.rank) == kitchen_table
    env.step("walk to bedroom")
    assert namer.resolve("table", ep.rank) == next(
        i for i in tables if ep.now.room_of(i) == ep.now.room_of(ep.now.character)
    )


def test_invalid_action_changes_nothing_and_the_episode_goes_on(derived_env):
    env = derived_env
    env.reset(SPEC.task(DRINK))
    before = env._episode.now.edges
    for bad in ("grab water glass", "open cupboard", "fly to the moon", "grab unicorn"):
        result = env.step(bad)  # the glass and the cupboard are out of reach at the start
        assert result.valid is False and result.observation == "Nothing happens."
        assert result.done is False and result.success is False and result.score == 0.0
    assert env._episode.now.edges == before
    refused = env.step("open cupboard").info
    assert "not close" in refused["reason"] and refused["error"] == "missing precondition"
    assert env.step("walk to cupboard").valid
    result = env.step("open cupboard")
    assert result.valid and "The cupboard is now open." in result.observation
    assert "water glass" in result.observation  # what the opened cupboard holds comes into view
    assert 0 < result.score < 1 and result.reward == result.score


def test_valid_actions_are_accepted_by_the_simulator(derived_env):
    env = derived_env
    task = SPEC.task(DRINK)
    env.reset(task)
    env.step("walk to cupboard")
    listed = env.valid_actions()
    assert "open cupboard" in listed and "walk to dining room" in listed
    assert "grab water glass" not in listed  # still inside the closed cupboard
    for action in [a for a in listed if a != "look around"][::7]:
        env.reset(task)
        env.step("walk to cupboard")
        assert env.step(action).valid, action


def test_snapshot_overlay_matches_the_simulators_own_dict(derived_env):
    env = derived_env
    task = SPEC.task(DRINK)
    actions = env.expert_actions(task)
    env.reset(task)
    for action in actions:
        env.step(action)
        ep = env._episode
        full = Snapshot.from_dict(ep.state.to_dict())
        fast = Snapshot.overlay(ep.scene.init, ep.state)
        assert fast.edges == full.edges
        assert {k: set(v["states"]) for k, v in fast.nodes.items()} == {
            k: set(v["states"]) for k, v in full.nodes.items()
        }


# -- goals and gold programs ---------------------------------------------------------------------
def test_goal_conditions_of_the_drink_program(derived_env):
    env = derived_env
    env.reset(SPEC.task(DRINK))
    assert set(env.conditions()) == {
        "cupboard is open",
        "water glass is on cupboard",
        "water glass is no longer inside cupboard",
        "water is inside water glass",
        "water is no longer inside cupboard",
    }


def test_gold_programs_succeed_through_textenv(env):
    assert isinstance(env, TextEnv)
    tasks = _sample()
    wins = 0
    for task in tasks:
        actions = env.expert_actions(task)
        start = env.reset(task)
        assert start.goal == task.goal
        result = _play(env, task, actions)
        wins += bool(result and result.success and result.done and result.score == 1.0)
    assert wins == len(tasks)


def test_a_program_stopped_halfway_is_not_a_success(env):
    for task in _sample()[:12] + [SPEC.task(WATCH_TV)]:
        actions = env.expert_actions(task)
        env.reset(task)
        completed_at = next(t for t, a in enumerate(actions) if env.step(a).success)
        # stop just before the command that completed it, and at half the program
        for cut in {completed_at, len(actions) // 2}:
            if cut > completed_at:
                continue
            result = _play(env, task, actions[:cut]) if cut else None
            assert result is None or (not result.success and not result.done and result.score < 1), (
                task.id,
                cut,
            )


def test_another_instance_of_the_same_kind_also_counts(derived_env):
    """Derived goals: a goal on one chair is met by another chair (objects are matched by kind),
    but not by a chair that was already in that state at the start."""
    env = derived_env
    found = None
    for task in SPEC.tasks("train"):
        sc = scene(task.data["program"], "derived")
        for c in sc.checker.conditions:
            if c.predicate == "ON" and c.subject == sc.init.character and c.present:
                others = [i for i in sc.namer.instances[sc.namer.class_of[c.target]] if i != c.target]
                if others:
                    found = (task, sc, c, others[0])
                    break
        if found:
            break
    assert found, "some program sits on a seat that has a twin"
    task, sc, condition, other = found
    only_seat = GoalChecker([condition], sc.init, sc.namer.instances, sc.namer.class_of)
    env.reset(task)
    assert only_seat.score(env._episode.now) == (0.0, False)
    label = sc.namer.label(other)
    assert env.step(f"walk to {label}").valid
    result = env.step(f"sit on {label}")
    assert result.valid and f"({other})" in result.info["script"]
    assert only_seat.score(env._episode.now) == (1.0, True)


# -- agents --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "name", ["nothinking", "react", "plan-and-act", "nothinking+evu", "react+evu", "plan-and-act+evu"]
)
def test_every_base_policy_plays_the_expert_to_success(name):
    task = SPEC.task(WATCH_TV)
    gold = VirtualHomeEnv().expert_actions(task)
    program = evu.build(name, env="virtualhome", mode="fused")
    with dspy.context(lm=ScriptedLM(gold_responder(gold))):
        pred = program(task=task)
    program.close()
    assert pred.success is True and pred.score == 1.0
    assert [r.action for r in pred.trajectory] == gold[: len(pred.trajectory)]
    assert all(r.valid for r in pred.trajectory)
    if name.endswith("+evu"):
        assert all(r.fields.get("belief_state") for r in pred.trajectory)
