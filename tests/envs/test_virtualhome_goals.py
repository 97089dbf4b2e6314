"""VirtualHome success from the benchmark's annotated goals: gold plays, cut plays, skipped and
reordered action goals, half-played programs, the evaluator's defects not copied, the manifest."""

from __future__ import annotations

import importlib.util
import json
import re

import pytest

import evu_programs as evu
from evu_programs.envs.virtualhome import SPEC, dataset
from evu_programs.envs.virtualhome.annotated import ANNOTATION_FILE, actions_done_in_order, annotations
from evu_programs.envs.virtualhome.graph import Snapshot
from evu_programs.envs.virtualhome.sim import package_dir
from evu_programs.errors import EvuError
from evu_programs.testing.scripted import ScriptedLM, gold_responder

pytestmark = [
    pytest.mark.virtualhome,
    pytest.mark.skipif(
        importlib.util.find_spec("virtualhome_eval") is None, reason="needs the virtualhome extra"
    ),
]

EMAIL = "file1003_2"  # Write an email: action goals TYPE then SWITCHOFF, no node or edge goal
DISHES = "file231_2"  # Wash dishes by hand: GRAB then WASH|RINSE|SCRUB|WIPE (the old gold miss)
WATCH_TV = "file1057_1"  # Watch TV: television ON and PLUGGED_IN, facing it, then LOOKAT|WATCH
THREE = (EMAIL, DISHES, WATCH_TV)
#: half-played gold programs of the 20-program sample whose annotated goals already hold:
#: Wash hands file672_1 washes its hands in the first half of its program
HALF_PLAYED_SUCCESSES = {"file672_1"}


@pytest.fixture(scope="module")
def env():
    environment = SPEC.make_env()
    yield environment
    environment.close()


def _play(environment, task, commands) -> list:
    """Every command in order (not stopping at done); the step results."""
    environment.reset(task)
    return [environment.step(c) for c in commands]


def _verb(command: str) -> str:
    """The simulator action our env ran for a command, e.g. "SWITCHOFF"."""
    return command.split("]")[0].lstrip("[")


def _raw(stem: str) -> dict:
    scene = json.loads((package_dir() / ANNOTATION_FILE).read_text())["scene_1"]
    return next(v[stem[4:]] for v in scene.values() if stem[4:] in v)


def _annotated_goals_hold(stem: str, graph: dict, scripts: list[str]) -> bool:
    """An oracle written apart from the env: the annotation file read directly, the simulator's
    full graph dict, and the script lines the env reported as run."""
    entry = _raw(stem)["vh_goal"]
    states = {n["id"]: set(n["states"]) for n in graph["nodes"]}
    edges = {(e["from_id"], e["relation_type"], e["to_id"]) for e in graph["edges"]}
    for goal in entry["goal"]:
        if "state" in goal:
            if goal["state"] not in states[goal["id"]]:
                return False
        else:
            hands = ("HOLDS_RH", "HOLDS_LH") if goal["relation_type"].startswith("HOLDS") else ()
            wanted = [(goal["from_id"], r, goal["to_id"]) for r in hands or (goal["relation_type"],)]
            if not any(w in edges for w in wanted):
                return False
    names = iter(_verb(s) for s in scripts)
    return all(any(name in group.split("|") for name in names) for group in entry["actions"])


# -- the three programs ------------------------------------------------------------------------
@pytest.mark.parametrize("stem", THREE)
def test_the_gold_program_succeeds(env, stem):
    task = SPEC.task(stem)
    results = _play(env, task, env.expert_actions(task))
    assert all(r.valid for r in results)
    assert results[-1].success and results[-1].done and results[-1].score == 1.0
    assert results[-1].info["goals"] == "annotated"


@pytest.mark.parametrize("stem", THREE)
def test_the_gold_program_minus_its_last_goal_achieving_action_fails(env, stem):
    task = SPEC.task(stem)
    gold = env.expert_actions(task)
    results = _play(env, task, gold)
    met = [r.info["conditions_met"] for r in results]
    last = max(t for t in range(len(gold)) if met[t] > (met[t - 1] if t else 0))
    cut = [c for t, c in enumerate(gold) if not (t >= last and c == gold[last])]
    assert len(cut) < len(gold)
    results = _play(env, task, cut)
    assert not any(r.success for r in results), (stem, gold[last])
    assert results[-1].score < 1.0


@pytest.mark.parametrize("stem", THREE)
def test_reaching_the_node_and_edge_goals_but_skipping_an_action_goal_fails(env, stem):
    task = SPEC.task(stem)
    goals = annotations()[stem]
    gold = env.expert_actions(task)
    env.reset(task)
    skipped_group = goals.actions[-1]
    kept = []
    for command in gold:  # leave out every command that would do the last action goal
        script = env.step(command).info["script"]
        if _verb(script) not in skipped_group:
            kept.append(command)
    assert len(kept) < len(gold)
    results = _play(env, task, kept)
    now = env.episode.now
    assert all(goals.node_met(now, g) for g in goals.nodes) and all(
        goals.edge_met(now, g) for g in goals.edges
    )
    assert not any(r.success for r in results)
    assert results[-1].score == pytest.approx((goals.size - 1) / goals.size)


@pytest.mark.parametrize(
    ("stem", "reordered", "then"),
    [
        (
            EMAIL,  # switch the computer off before typing: SWITCHOFF, then TYPE
            [
                "run to home office",
                "walk to computer 2",
                "switch on computer 2",
                "switch off computer 2",
                "find keyboard 2",
                "grab keyboard 2",
                "type on keyboard 2",
            ],
            ["switch on computer 2", "switch off computer 2"],
        ),
        (
            DISHES,  # wash the plate before grabbing it: WASH, then GRAB
            ["walk to dining room", "walk to plate", "wash plate", "grab plate"],
            ["wash plate"],
        ),
    ],
)
def test_action_goals_out_of_order_fail(env, stem, reordered, then):
    task = SPEC.task(stem)
    results = _play(env, task, reordered)
    assert all(r.valid for r in results), [r.info for r in results if not r.valid]
    order = [g for g in annotations()[stem].actions]
    executed = env.episode.executed
    assert all(any(a in group for a in executed) for group in order)  # every action goal was done
    assert not any(r.success for r in results)  # ... but not in the annotated order
    assert results[-1].score == pytest.approx(1 / len(order))
    later = [env.step(c) for c in then]  # the second goal done once more, after the first: success
    assert later[-1].success and later[-1].score == 1.0


def test_actions_in_order_counts_the_leading_goals_done_in_order():
    goals = [("GRAB",), ("WASH", "RINSE")]
    assert actions_done_in_order(goals, ["WALK", "GRAB", "WALK", "RINSE"]) == 2
    assert actions_done_in_order(goals, ["RINSE", "GRAB"]) == 1
    assert actions_done_in_order(goals, ["WASH", "WALK"]) == 0  # the second goal alone counts nothing
    assert actions_done_in_order([("LOOKAT", "WATCH")], ["LOOKAT_SHORT"]) == 1
    assert actions_done_in_order([], []) == 0


# -- half-played gold programs -------------------------------------------------------------------
def test_half_played_gold_programs_succeed_only_where_the_annotated_goals_hold(env):
    tasks = sorted(
        (t for split in ("train", "seen", "unseen") for t in SPEC.tasks(split)), key=lambda t: t.id
    )
    sample = tasks[:: len(tasks) // 20][:20]
    assert len(sample) == 20
    succeeded = set()
    for task in sample:
        gold = env.expert_actions(task)
        results = _play(env, task, gold[: len(gold) // 2])
        scripts = [r.info["script"] for r in results if r.valid and "script" in r.info]
        truth = _annotated_goals_hold(task.name, env.episode.state.to_dict(), scripts)
        reported = bool(results and results[-1].success)
        assert reported == truth, task.name
        if reported:
            succeeded.add(task.name)
    assert succeeded == HALF_PLAYED_SUCCESSES


# -- the annotation, read correctly ----------------------------------------------------------------
def test_the_annotation_is_read_whole():
    found = annotations()
    assert len(found) == 342
    assert len({g.title for g in found.values()}) == 26
    assert sum(bool(g.actions) for g in found.values()) == 149
    assert sorted(s for s, g in found.items() if not g.size) == [
        "file339_1",
        "file627_1",
        "file84_1",
        "file93_1",
    ]
    assert found[EMAIL].actions == (("TYPE",), ("SWITCHOFF",))
    assert found[WATCH_TV].nodes == ((410, "ON"), (410, "PLUGGED_IN"))
    assert found[WATCH_TV].edges == ((65, "FACING", 410),)


def test_action_goals_keep_the_order_of_the_temporal_formula():
    """The evaluator's `set` reorders these 13 programs' two action goals; we keep the annotation's."""
    two = {s: g for s, g in annotations().items() if len(g.actions) > 1}
    assert len(two) == 13
    for stem, goals in two.items():
        formula = goals.formula
        starts = [min(formula.index(f"{a}(") for a in group if f"{a}(" in formula) for group in goals.actions]
        assert starts == sorted(starts), stem


def test_every_edge_goal_counts_and_the_gold_final_graphs_meet_them_all():
    """Not the evaluator's loop, which stops at the first matched edge: the 37 programs annotated
    with two or more edge goals pass on their own final graph (the evaluator drops them all)."""
    many = [s for s in annotations() if len({json.dumps(g) for g in _edge_goals(s)}) > 1]
    assert len(many) == 37
    for stem in many:
        program = dataset.program(stem)
        _, final = dataset.load_graphs(program.locator)
        executed = [re.match(r"\[(\w+)\]", line).group(1) for line in program.lines]
        assert annotations()[stem].score(Snapshot.from_dict(final), executed) == (1.0, True), stem
    # file688_1 (Drink) asks for the water glass in both hands; either hand meets the merged goal
    assert annotations()["file688_1"].edges == ((65, "HOLDS", 1000),)


def _edge_goals(stem: str) -> list[dict]:
    return [g for g in _raw(stem)["vh_goal"]["goal"] if "relation_type" in g]


# -- splits, options, manifest -----------------------------------------------------------------------
def test_default_splits_hold_the_annotated_programs_and_unannotated_the_rest():
    by_split = {s: SPEC.tasks(s) for s in SPEC.splits}
    assert {s: len(t) for s, t in by_split.items()} == {
        "train": 225,
        "seen": 47,
        "unseen": 66,
        "unannotated": 180,
    }
    default = {t.name for s in ("train", "seen", "unseen") for t in by_split[s]}
    assert default == {s for s, g in annotations().items() if g.size}
    assert all(t.data["annotated"] for s in ("train", "seen", "unseen") for t in by_split[s])
    assert not any(t.data["annotated"] for t in by_split["unannotated"])


def test_an_unannotated_program_needs_the_derived_goals(env):
    task = SPEC.tasks("unannotated")[0]
    with pytest.raises(EvuError, match="goals='derived'"):
        env.reset(task)
    derived = SPEC.make_env(goals="derived")
    derived.reset(task)
    result = derived.step("look around")
    assert result.info["goals"] == "derived" and result.info["conditions"] > 0
    # the derived goals of a default-split program demand the gold program's side effects
    derived.reset(SPEC.task(EMAIL))
    assert "you are sitting" in derived.conditions()
    env.reset(SPEC.task(EMAIL))
    assert env.conditions() == ["you did, in this order: type, then switchoff"]


def test_the_file231_2_gold_program_succeeds(env):
    task = SPEC.task(DISHES)
    gold = env.expert_actions(task)
    assert gold.index("find dish soap") < gold.index("grab plate") < gold.index("grab dish soap")
    results = _play(env, task, gold)
    assert all(r.valid for r in results)
    assert results[-1].success
    assert SPEC.make_env(goals="derived").expert_actions(task) == gold


def test_the_manifest_records_the_goal_source(tmp_path):
    task = SPEC.task(WATCH_TV)
    gold = SPEC.make_env().expert_actions(task)
    for options, goals in ((None, "annotated"), ({"goals": "derived"}, "derived")):
        out = tmp_path / goals
        result = evu.run(
            "nothinking",
            env="virtualhome",
            tasks=[task],
            model=ScriptedLM(gold_responder(gold)),
            out=out,
            env_options=options,
        )
        assert result.records[0].success is True
        manifest = json.loads((out / "manifest.json").read_text())
        assert manifest["env_facts"]["goals"] == goals
        assert manifest["env_options"] == (options or {})
    assert SPEC.manifest_facts()["goal_source"].endswith(ANNOTATION_FILE)
    with pytest.raises(evu.UnknownNameError, match="annotated, derived"):
        SPEC.make_env(goals="final-graph")
