"""Expert annotation: the expert's actions, the LM's other fields, the program's own prompts."""

from __future__ import annotations

import json

import pytest

import evu_programs as evu
from evu_programs.program.annotate import AnnotatingProgram
from evu_programs.prompting.parsing import parse_labelled
from evu_programs.runs.episode import play_episode
from evu_programs.testing.lightenv import LIGHT_SPEC
from evu_programs.testing.scripted import ScriptedLM, gold_responder

from_prompt = gold_responder  # with no actions queued it answers every requested field with filler


@pytest.mark.parametrize("mode", ["fused", "chained"])
@pytest.mark.parametrize("variant", evu.variants())
def test_expert_samples_are_what_the_program_would_send(variant, mode):
    """Annotating an expert path gives, step by step, the very prompt and completion a normal
    run of the same variant sends and receives when its LM writes the same fields and actions."""
    task = next(t for t in LIGHT_SPEC.tasks("seen") if t.name == "stash")
    expert = LIGHT_SPEC.make_env().expert_actions(task)
    chosen = evu.get_variant(variant)
    normal = evu.build(chosen, env=LIGHT_SPEC, mode=mode)
    played = play_episode(normal, task, ScriptedLM(gold_responder(expert)), "scripted/gold")
    annotator = AnnotatingProgram.of(evu.build(chosen, env=LIGHT_SPEC, mode=mode))
    lm = ScriptedLM(from_prompt([]))
    annotated = play_episode(annotator, task, lm, "scripted/gold")
    normal.close(), annotator.close()
    assert played.success and annotated.success and annotated.steps == len(expert)
    assert [s.action for s in annotated.trajectory] == expert
    sent = [c for s in played.trajectory for c in s.calls]
    samples = [c for s in annotated.trajectory for c in s.calls if c.origin == "expert"]
    assert len(samples) == len(sent)
    for a, b in zip(sent, samples, strict=True):
        assert (b.step, b.messages, b.completion) == (a.step, a.messages, a.completion)
    asked = [c for s in annotated.trajectory for c in s.calls if c.origin == "annotation"]
    assert len(asked) == len(lm.requests)  # the LM saw only annotation prompts
    others = [f for f in chosen.fields if f != "action"]
    assert bool(asked) == bool(others)
    for step in annotated.trajectory:
        assert step.parse_error is None and all(step.fields.values())


def test_a_strict_estimate_does_not_see_the_chosen_action():
    task = LIGHT_SPEC.tasks("seen")[0]
    program = AnnotatingProgram.of(evu.build("react+evu", env=LIGHT_SPEC, mode="chained"))
    lm = ScriptedLM(from_prompt([]))
    record = play_episode(program, task, lm, "scripted/gold")
    program.close()
    first = [c for c in record.trajectory[1].calls if c.origin == "annotation"]
    assert [c.step for c in first] == ["estimate", "verify", "update", "think"]
    assert "Chosen Action:" not in first[0].messages[-1]["content"]
    chosen = f"Chosen Action: {record.trajectory[1].action}"
    assert all(chosen in c.messages[-1]["content"] for c in first[1:])
    assert "Observation:" not in first[0].messages[-1]["content"]


class _ExpertSpy:
    """A TextEnv proxy that remembers the expert path it handed out for each task (ScienceWorld's
    gold path can differ from one load of a task to the next)."""

    def __init__(self, env, paths: dict):
        self._env, self._paths = env, paths

    def __getattr__(self, name):
        return getattr(self._env, name)

    def expert_actions(self, task):
        self._paths[task.id] = self._env.expert_actions(task)
        return self._paths[task.id]


@pytest.fixture()
def spied_sw(sw_spec):
    """The shared-engine ScienceWorld spec, recording expert paths in `.paths`."""
    paths: dict[str, list[str]] = {}
    base = type(sw_spec)

    class Spied(base):
        def make_env(self, **options):
            return _ExpertSpy(base.make_env(self, **options), paths)

    spec = Spied()
    spec.paths = paths
    return spec


@pytest.fixture(scope="module")
def sw_train_tasks(sw_spec):
    names = ("lifespan-longest-lived", "find-non-living-thing")  # gold paths of 5-6 steps
    return [next(t for t in sw_spec.tasks("train") if t.name == n) for n in names]


def test_scienceworld_gold_episodes_annotate_and_export(spied_sw, sw_train_tasks, tmp_path):
    tasks = sw_train_tasks
    result = evu.annotate("react+evu", env=spied_sw, tasks=tasks, out=tmp_path / "ann",
                          model=ScriptedLM(from_prompt([])), cache_dir=tmp_path / "cache")  # fmt: skip
    assert [r.episode_id for r in result.kept] == [t.id for t in tasks] and result.dropped == {}
    for record in result.kept:
        gold = spied_sw.paths[record.episode_id]
        assert record.success and record.score == 100
        assert [s.action for s in record.trajectory] == gold[: record.steps]  # played until success
        for step in record.trajectory:
            assert set(step.fields) == {"expectation", "verification", "belief_state", "thought"}
            assert all(step.fields.values())
            assert [c.origin for c in step.calls] == ["annotation", "expert"]
            assert f"Chosen Action: {step.action}" in step.calls[0].messages[-1]["content"]
    notes = json.loads((tmp_path / "ann" / "annotation.json").read_text())
    assert notes["kept"] == 2 and notes["dropped"] == {} and notes["steps_missing_fields"] == 0
    assert notes["annotator"] == "lm"

    exported = evu.export(result.out, "messages", out=tmp_path / "sft.jsonl")
    rows = [json.loads(line) for line in exported.path.read_text().splitlines()]
    steps = [s for r in result.kept for s in r.trajectory]
    assert len(rows) == len(steps) == exported.samples
    assert exported.dropped == {"annotation": len(steps)}
    for row, step in zip(rows, steps, strict=True):
        assert row["messages"][:-1] == step.calls[1].messages  # the program's own prompt
        target = row["messages"][-1]["content"]
        names = ["expectation", "verification", "belief_state", "thought", "action"]
        values, _ = parse_labelled(target, names)
        assert values["action"] == step.action and all(values.values())
        assert "Chosen Action" not in row["messages"][0]["content"] + row["messages"][1]["content"]
    assert "Expert annotation" in exported.card.read_text()


def test_an_expert_path_that_falls_short_is_dropped_and_counted(sw_spec, sw_train_tasks, tmp_path):
    task = sw_train_tasks[1]  # its gold path has 5 steps, the last one completes the task
    result = evu.annotate("react+dbi", env=sw_spec, tasks=[task], out=tmp_path / "short", max_steps=3,
                          model=ScriptedLM(from_prompt([])), cache_dir=tmp_path / "cache")  # fmt: skip
    assert result.kept == [] and result.dropped == {"expert_failed": [task.id]}
    assert (tmp_path / "short" / "episodes.jsonl").read_text() == ""
    notes = json.loads((tmp_path / "short" / "annotation.json").read_text())
    assert notes["dropped"] == {"the expert path did not reach success": 1}
    assert notes["dropped_episodes"] == {"expert_failed": [task.id]}


@pytest.mark.alfworld
def test_alfworld_generated_game_annotates_in_chained_mode(tmp_path, monkeypatch):
    pytest.importorskip("alfworld")
    from evu_programs.envs.alfworld import SPEC, generate_games

    kinds = ["pick_and_place_simple"]
    generate_games(tmp_path / "games", per_type=1, seed=3, split="train", task_types=kinds)
    monkeypatch.setenv("ALFWORLD_DATA", str(tmp_path / "games"))
    task = SPEC.tasks("train")[0]
    env = SPEC.make_env()
    try:
        expert = env.expert_actions(task)
    finally:
        env.close()
    result = evu.annotate("plan-and-act+evu", env="alfworld", tasks=[task], mode="chained",
                          out=tmp_path / "ann", model=ScriptedLM(from_prompt([])))  # fmt: skip
    (record,) = result.kept
    assert record.success and [s.action for s in record.trajectory] == expert
    assert record.trajectory[0].fields["plan"] and "plan" not in record.trajectory[1].fields
    for step in record.trajectory:
        assert step.fields["belief_state"] and step.fields["expectation"] and step.fields["verification"]
    exported = evu.export(result.out, "sharegpt", out=tmp_path / "sft.json")
    acts = [s for s in exported.selection.samples if s.step == "act"]
    assert [s.completion for s in acts] == [f"Action: {a}" for a in expert]
    assert exported.samples == 5 + 4 * (len(expert) - 1)  # estimate, verify, update, (plan), act


@pytest.mark.alfworld
def test_alfworld_env_annotation_plays_the_searching_expert_and_measures_it(tmp_path, monkeypatch):
    """The env annotator's ALFWorld default is the searching expert with refused mistakes: every
    refused step is verified as contradicted at the next step, beliefs stay true, and
    annotation.json holds the measured shares; `expert=planner` keeps the planner's path."""
    pytest.importorskip("alfworld")
    from evu_programs.envs.alfworld import SPEC, generate_games
    from evu_programs.envs.alfworld.expert import path_stats
    from evu_programs.export.grounded import check_run, parse_belief

    generate_games(tmp_path / "games", per_type=1, seed=11, split="train")
    monkeypatch.setenv("ALFWORLD_DATA", str(tmp_path / "games"))
    monkeypatch.setenv("EVU_CATALOGUE_DIR", str(tmp_path / "catalogue"))
    tasks = SPEC.tasks("train")
    result = evu.annotate("react+evu", env="alfworld", tasks=tasks, out=tmp_path / "ann", annotator="env")
    assert len(result.kept) == len(tasks) and result.dropped == {}
    manifest = json.loads((result.out / "manifest.json").read_text())
    assert manifest["env_options"] == {"expert": "search"}
    assert manifest["env_facts"]["expert"] == "search" and manifest["env_facts"]["expert_failure_rate"] > 0
    steps = [s for r in result.kept for s in r.trajectory]
    refused = 0
    for record in result.kept:
        trajectory = record.trajectory
        assert record.success and trajectory[-1].valid
        for step, after in zip(trajectory, trajectory[1:], strict=False):
            verdict = after.fields["verification"]
            assert verdict.startswith("contradicted" if not step.valid else "confirmed"), verdict
            if not step.valid:
                refused += 1
                assert "Nothing happens." in verdict
                held = {f.value for f in parse_belief(after.fields["belief_state"])[0] if f.key == "holding"}
                if step.action.startswith("take "):  # the belief holds what the agent holds, not the wish
                    assert step.action.split(" from ")[0][5:] not in held
    assert refused > 0
    check = check_run(result.out)
    assert check.violations == [] and check.confirmed == check.stated > 0
    notes = json.loads((result.out / "annotation.json").read_text())
    assert notes["contradicted_share"] == round(refused / len(steps), 4)
    assert 0.05 <= notes["contradicted_share"] <= 0.3
    stats = [
        path_stats([s.action for s in r.trajectory], [s.valid for s in r.trajectory]) for r in result.kept
    ]
    assert notes["search_steps_share"] == round(sum(p.search_steps for p in stats) / len(steps), 4) > 0
    assert notes["mean_receptacles_before_first_take"] > 1

    planned = evu.annotate("react+evu", env="alfworld", tasks=tasks[:2], out=tmp_path / "planner",
                           annotator="env", env_options={"expert": "planner"})  # fmt: skip
    notes = json.loads((planned.out / "annotation.json").read_text())
    assert (notes["contradicted_share"], notes["search_steps_share"]) == (0.0, 0.0)
    assert notes["mean_receptacles_before_first_take"] == 1.0
    assert all(s.valid for r in planned.kept for s in r.trajectory)


def test_a_copied_placeholder_is_no_annotation_and_is_not_exported(tmp_path):
    """Small models copy the format block (`Belief State: <belief_state>`); such a step counts as
    missing its field, and its sample is dropped from the export as unparsed."""
    task = next(t for t in LIGHT_SPEC.tasks("seen") if t.name == "stash")
    copy_placeholders = gold_responder([], filler=lambda n: f"<{n}>" if n == "belief_state" else "ok")
    result = evu.annotate("react+dbi", env=LIGHT_SPEC, tasks=[task], out=tmp_path / "ann",
                          model=ScriptedLM(copy_placeholders), cache_dir=tmp_path / "cache")  # fmt: skip
    (record,) = result.kept
    assert all(s.parse_error == "missing: belief_state" for s in record.trajectory)
    assert result.steps_missing_fields == record.steps
    exported = evu.export(result.out, "messages", out=tmp_path / "sft.jsonl")
    assert exported.samples == 0
    assert exported.dropped == {"annotation": record.steps, "unparsed": record.steps}


def test_constrained_annotation_records_both_grammars(tmp_path):
    """Under `actions`, the annotation call carries the `format` grammar of its own fields and the
    expert sample records the grammar the program would have sent (the valid actions spelled out)."""
    import dspy

    from evu_programs.runs.store import read_grammars
    from evu_programs.testing.mock_server import MockServer

    task = next(t for t in LIGHT_SPEC.tasks("seen") if t.name == "fetch")
    with MockServer() as server:
        lm = dspy.LM("openai/gemma3-270m", api_base=server.api_base, api_key="sk-mock", temperature=0.0,
                     max_tokens=300)  # fmt: skip
        result = evu.annotate("react+evu", env=LIGHT_SPEC, tasks=[task], out=tmp_path / "ann", model=lm,
                              constrain="actions", cache_dir=tmp_path / "cache")  # fmt: skip
    (record,) = result.kept
    grammars = read_grammars(result.out)
    for step in record.trajectory:
        asked, expert = step.calls
        own, program = grammars[asked.grammar], grammars[expert.grammar]
        assert asked.origin == "annotation" and "(format)" in own.splitlines()[0]
        assert "Action: " not in own and "Thought: " in own
        assert expert.origin == "expert" and expert.constraint == "actions"
        assert "(actions)" in program.splitlines()[0] and "Action: " in program
        assert expert.lm_kwargs["extra_body"] == {"grammar": expert.grammar}
        assert expert.model == asked.model == "openai/gemma3-270m"


@pytest.mark.virtualhome
def test_virtualhome_gold_programs_annotate():
    pytest.importorskip("virtualhome_eval")
    import tempfile

    tasks = evu.get_spec("virtualhome").tasks("train")[:2]
    with tempfile.TemporaryDirectory() as out:
        result = evu.annotate("react+evu", env="virtualhome", tasks=tasks, mode="chained", out=f"{out}/ann",
                              model=ScriptedLM(from_prompt([])))  # fmt: skip
    assert [r.episode_id for r in result.kept] == [t.id for t in tasks] and result.dropped == {}
    for record in result.kept:
        assert record.success and all(s.fields["belief_state"] for s in record.trajectory)
        assert [c.origin for c in record.trajectory[0].calls].count("expert") == 5  # estimate..act
