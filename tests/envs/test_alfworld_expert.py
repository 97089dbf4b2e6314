"""ALFWorld's searching expert on generated games: it wins, searches in the prior's order without
the hidden location, remembers what it saw, injects refused mistakes at the asked rate, and the
same seed gives the same path; its env options; the train prior leaves the played game out."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest

import evu_programs as evu
from evu_programs.errors import EvuError

pytestmark = pytest.mark.alfworld

_USES = ("take ", "use ")


@pytest.fixture(autouse=True)
def _prior_cache(tmp_path_factory, monkeypatch):
    """The train prior's disk cache goes to a folder of this module's own."""
    monkeypatch.setenv("EVU_CATALOGUE_DIR", str(tmp_path_factory.getbasetemp() / "catalogue"))


@pytest.fixture(scope="module")
def games(tmp_path_factory):
    """Two generated train games of each task type; ALFWORLD_DATA points at them."""
    pytest.importorskip("alfworld")
    from evu_programs.envs.alfworld import generate_games

    root = tmp_path_factory.mktemp("alfworld-expert")
    generate_games(root / "games", per_type=2, seed=11, split="train")
    old = os.environ.get("ALFWORLD_DATA")
    os.environ["ALFWORLD_DATA"] = str(root / "games")
    try:
        yield evu.get_spec("alfworld").tasks("train")
    finally:
        if old is None:
            os.environ.pop("ALFWORLD_DATA", None)
        else:
            os.environ["ALFWORLD_DATA"] = old


def _paths(tasks, **options):
    """Each task's expert path (`ExpertPath`) under the env options, and each task's start state."""
    env = evu.get_spec("alfworld").make_env(**options)
    try:
        out = {}
        for task in tasks:
            env.reset(task)
            out[task.id] = (env.expert_path(task), env.world_state())
        return out
    finally:
        env.close()


@pytest.fixture(scope="module")
def searched(games, tmp_path_factory):
    """Every game's searching-expert path (default failure rate) and start state."""
    os.environ["EVU_CATALOGUE_DIR"] = str(tmp_path_factory.getbasetemp() / "catalogue")
    try:
        return _paths(games, expert="search")
    finally:
        os.environ.pop("EVU_CATALOGUE_DIR", None)


def _one_per_type(tasks):
    return list({t.task_type: t for t in tasks}.values())


def _kind(name: str) -> str:
    return re.sub(r"\s+\d+$", "", name)


def _target(task) -> str:
    from evu_programs.envs.alfworld.expert import _goal

    return _goal(task.data["game_file"]).obj


def _reached_before_first_take(path) -> list[str]:
    reached: list[str] = []
    for step in path.steps:
        if step.role != "failure" and step.action.startswith("take "):
            return reached
        if step.role != "failure" and step.action.startswith("go to ") and step.action[6:] not in reached:
            reached.append(step.action[6:])
    return reached


def test_the_searching_expert_wins_every_game_and_the_env_agrees(games, searched):
    assert all(p.won and not p.fallback for p, _ in searched.values())
    env = evu.get_spec("alfworld").make_env(expert="search")
    try:
        for task in _one_per_type(games):
            path, _ = searched[task.id]
            assert env.expert_actions(task) == path.actions  # what the annotator plays
            env.reset(task)
            results = [env.step(a) for a in path.actions]
            assert results[-1].success and not any(r.done for r in results[:-1])
            assert [r.observation for r in results] == [s.observation for s in path.steps]
            assert [r.valid for r in results] == [s.role != "failure" for s in path.steps]
    finally:
        env.close()


def test_it_searches_in_the_prior_order_and_stops_at_the_first_target_seen(games, searched):
    """The receptacles reached before the first take are a prefix of the prior's order (computed
    here from the train games without the played one and the listed receptacles alone), and the
    search ends at the first of them that holds a target: where the target is plays no part."""
    from evu_programs.envs.alfworld.expert import prior_for

    wrong_first = 0
    planner = evu.get_spec("alfworld").make_env()
    for task in games:
        path, start = searched[task.id]
        target = _target(task)
        order = prior_for(task.data["game_file"]).order(target, start.places)
        assert path.order == order
        reached = _reached_before_first_take(path)
        assert reached == order[: len(reached)], task.id
        holding = {o.parent for o in start.objects if _kind(o.name) == target}
        first = next(i for i, r in enumerate(order) if r in holding)
        assert len(reached) == first + 1, task.id
        wrong_first += order[0] not in holding
        assert planner.expert_actions(task)[0][6:] in holding  # the planner goes straight there
    planner.close()
    assert wrong_first >= 3  # the prior's first guess is wrong in several games


def test_it_goes_back_to_what_it_saw(games, searched):
    """A look or two-object task returns to a receptacle it left, to take or use what it had seen
    there: the object was named there before it left."""
    returns = 0
    for task in games:
        if task.task_type not in ("look_at_obj_in_light", "pick_two_obj_and_place"):
            continue
        path, _ = searched[task.id]
        steps = [s for s in path.steps if s.role != "failure"]
        for i, step in enumerate(steps[:-1]):
            nxt = steps[i + 1].action
            if not step.action.startswith("go to ") or not nxt.startswith(_USES):
                continue
            place = step.action[6:]
            earlier = [j for j in range(i) if steps[j].action == f"go to {place}"]
            if not earlier:
                continue
            thing = nxt.split(" from ")[0].split(" ", 1)[1]
            seen = " ".join(s.observation for s in steps[earlier[0] : i])
            assert thing in seen, (task.id, nxt)
            returns += 1
    assert returns >= 2


def test_failures_at_a_rate_are_refused_steps_and_the_episode_still_wins(games, searched):
    from evu_programs.envs.alfworld.expert import DEFAULT_FAILURE_RATE

    def share(paths):
        steps = [s for p, _ in paths.values() for s in p.steps]
        return sum(s.role == "failure" for s in steps) / len(steps)

    assert abs(share(searched) - DEFAULT_FAILURE_RATE) < 0.07
    some = _one_per_type(games)
    heavy = _paths(some, expert="search", expert_failure_rate=0.3)
    assert abs(share(heavy) - 0.3) < 0.08
    for path, _ in heavy.values():
        assert path.won and not path.fallback
        for step in path.steps:
            assert (step.observation == "Nothing happens.") == (step.role == "failure")
        kinds = {s.action.split(" ")[0] for s in path.steps if s.role == "failure"}
        assert kinds <= {"go", "open", "take"}
    clean = _paths(some, expert="search", expert_failure_rate=0)
    for task in some:
        # a refused step changes neither the game nor what the expert knows: without them the
        # path is the same one
        kept = [s.action for s in searched[task.id][0].steps if s.role != "failure"]
        assert clean[task.id][0].actions == kept


def test_the_same_seed_gives_the_same_path_in_a_fresh_env(games, searched):
    some = games[:3]
    again = _paths(some, expert="search")
    other = _paths(some, expert="search", expert_seed=7)
    assert all(again[t.id][0].actions == searched[t.id][0].actions for t in some)
    assert any(other[t.id][0].actions != searched[t.id][0].actions for t in some)


def test_the_planner_stays_available(games):
    """`expert=planner` (the default) is the planner's plan, the one the generator checked; with a
    failure rate it is the same plan with refused mistakes between its steps."""
    task = games[-1]
    env = evu.get_spec("alfworld").make_env()
    try:
        plan = env.expert_actions(task)
        env.reset(task)
        assert all(env.step(a).valid for a in plan) and env.world_state() is not None
    finally:
        env.close()
    assert plan == json.loads(Path(task.data["game_file"]).read_text())["walkthrough"]
    with_failures = _paths([task], expert="planner", expert_failure_rate=0.4)[task.id][0]
    assert with_failures.won and any(s.role == "failure" for s in with_failures.steps)
    assert [s.action for s in with_failures.steps if s.role != "failure"] == plan


def test_expert_options_are_checked_in_one_line():
    spec = evu.get_spec("alfworld")
    assert spec.manifest_facts() == {"expert": "planner", "expert_failure_rate": 0.0, "expert_seed": 0}
    assert spec.manifest_facts(expert="search")["expert_failure_rate"] > 0
    for bad in ({"expert": "oracle"}, {"expert_failure_rate": 0.9}, {"expert_seed": "x"}, {"nope": 1}):
        with pytest.raises(EvuError) as err:
            spec.manifest_facts(**bad)
        assert "\n" not in str(err.value) and "alfworld" in str(err.value)


def test_the_prior_comes_from_the_train_games_without_the_one_played(games):
    from collections import Counter

    from evu_programs.envs.alfworld.expert import game_counts, prior_for, train_prior

    prior = train_prior()
    assert prior.games == len(games)
    played = games[0].data["game_file"]
    left_out = prior_for(played)
    pairs: Counter = Counter()
    for task in games[1:]:
        pairs.update(game_counts(task.data["game_file"])[0])
    assert left_out.games == len(games) - 1 and dict(left_out.pairs) == dict(pairs)
    assert train_prior() is prior  # computed once
