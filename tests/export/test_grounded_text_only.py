"""Env-annotated fields from the text alone: a belief at step t names only objects, places and
attributes that the observations up to t stated; cutting the expert path after step t leaves
every field of steps 0..t but the plan byte-identical; thoughts carry no plan, step count or
expected effect, vary in wording and do not depend on the interpreter's hash seed."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from collections.abc import Sequence

import pytest

from evu_programs.envs.facts import AGENT, TASK, Fact, format_belief, parse_belief
from evu_programs.export.grounded import ENV_ANNOTATOR, env_facts
from evu_programs.export.grounded.tracker import BeliefTracker, Moment, walk
from evu_programs.testing.lightenv import LIGHT_SPEC

FORWARD = {"plan"}  # the one field that may look ahead: a plan-and-act agent's own plan
_POWER = {"on": r"turn(?:ed)? on|switch(?:ed)? on|activated|is now on",
          "off": r"turn(?:ed)? off|switch(?:ed)? off|deactivated|is now off"}  # fmt: skip
_PROPERTY = {"hot": "heat", "cool": "cool", "clean": "clean", "sliced": "slice"}


def _names(name: str, text: str) -> bool:
    return re.search(rf"(?<![\w-]){re.escape(name.lower())}(?![\w-])", text.lower()) is not None


def _sentences(observations: Sequence[str]) -> list[str]:
    return [s for o in observations for s in re.split(r"(?<=\.)\s+|\n", o.lower()) if s.strip()]


def _attribute_said(fact: Fact, sentences: Sequence[str]) -> bool:
    """Some sentence names `fact`'s object with that value: in the brackets right after its name
    (`microwave (off, open)`), or, in a sentence without brackets, in words (`The fridge 1 is
    closed.`, `a oven, which is turned off.`, `You heat the egg 1 using ...`)."""
    name = re.escape(fact.subject.lower())
    for sentence in sentences:
        match = re.search(rf"(?<![\w-]){name}(?![\w-])(?: \(([^)]*)\))?", sentence)
        if match is None:
            continue
        if match[1] is not None:
            if fact.value in [w.strip() for w in match[1].split(",")]:
                return True
            continue
        if "(" in sentence:
            continue
        if fact.key == "open" and re.search(rf"\b{fact.value}\b", sentence):
            return True
        if fact.key == "power" and re.search(_POWER[fact.value], sentence):
            return True
        if fact.key == "is" and _PROPERTY.get(fact.value, fact.value) in sentence:
            return True
    return False


def assert_said_so_far(moments: Sequence[Moment], fields: Sequence[dict[str, str]]) -> int:
    """Every fact of each step's belief was stated by the observations up to that step; returns
    the number of facts checked."""
    checked = 0
    for t, step in enumerate(fields):
        seen = [m.observation for m in moments[: t + 1]]
        text = " | ".join(seen)
        facts, unread = parse_belief(step["belief_state"])
        assert unread == []
        for fact in facts:
            checked += 1
            where = (t, format_belief([fact]))
            if fact.subject == TASK:
                continue  # the env's own progress report (its objects: see names_seen)
            if fact.subject == AGENT:
                assert fact.value == "nothing" or _names(fact.value, text), where
                continue
            assert _names(fact.subject, text), where
            if fact.key in ("in", "on"):  # one observation names the thing and its holder or room
                assert any(_names(fact.subject, o) and _names(fact.value, o) for o in seen), where
            else:
                assert _attribute_said(fact, _sentences(seen)), where
    return checked


def assert_cut_changes_nothing(spec, env, task, actions: Sequence[str], cuts: Sequence[int]) -> None:
    """Annotating `actions[:k]` gives steps 0..k-1 the same fields (but the plan) as the whole
    path, and `walk` the same beliefs and knowledge up to step k."""
    facts = env_facts(spec)
    full = ENV_ANNOTATOR.write(spec, env, task, actions)
    actions = actions[: len(full)]  # the steps played (an episode ends once its task is done)
    whole = walk(facts, env, task, actions)
    for k in [k for k in cuts if k < len(actions)]:
        cut = ENV_ANNOTATOR.write(spec, env, task, actions[:k])
        assert len(cut) == k
        for t in range(k):
            for name, text in full[t].items():
                if name not in FORWARD:
                    assert cut[t][name] == text, (task.id, k, t, name)
        short = walk(facts, env, task, actions[:k])
        assert [m.belief for m in short] == [m.belief for m in whole[: k + 1]]
        assert [m.known for m in short] == [m.known for m in whole[: k + 1]]


def assert_thoughts_look_ahead_nowhere(spec, env, task, actions: Sequence[str]) -> None:
    """No plan, step number or plan length, and not the effect the next expectation states;
    the reflection names no remaining path or count."""
    facts = env_facts(spec)
    fields = ENV_ANNOTATOR.write(spec, env, task, actions)
    moments = walk(facts, env, task, actions)
    for t, step in enumerate(fields):
        text = step["thought"]
        assert text.strip() and "plan" not in text.lower() and "step" not in text.lower(), text
        assert not re.search(rf"\bof {len(actions)}\b", text) and "expected" not in text.lower()
        effect = format_belief(facts.expected(actions[t], moments[t].known))
        assert not effect or effect not in text, (t, text)
        assert "remaining" not in step["reflection"] and not re.search(r"\d+ actions?\b", step["reflection"])


# -- the light env (fast): every seen task ------------------------------------------------------


@pytest.fixture(scope="module")
def light():
    env = LIGHT_SPEC.make_env()
    tasks = LIGHT_SPEC.tasks("seen")
    yield env, [(t, env.expert_actions(t)) for t in tasks]
    env.close()


def test_light_beliefs_are_said_and_do_not_see_the_future(light):
    env, paths = light
    checked = 0
    for task, actions in paths:
        fields = ENV_ANNOTATOR.write(LIGHT_SPEC, env, task, actions)
        checked += assert_said_so_far(walk(env_facts(LIGHT_SPEC), env, task, actions), fields)
        assert_cut_changes_nothing(LIGHT_SPEC, env, task, actions, range(1, len(actions)))
        assert_thoughts_look_ahead_nowhere(LIGHT_SPEC, env, task, actions)
    assert checked > 10 * len(paths)


def test_a_container_seen_closed_stays_closed_until_the_text_says_otherwise(light):
    """The light env's `look` states each container's door; an object never named is never
    believed, even where the true state holds it in plain view of a later step."""
    env, paths = light
    task, actions = paths[0]
    facts = env_facts(LIGHT_SPEC)
    moments = walk(facts, env, task, actions)
    for m in moments:
        for fact in m.belief:
            if fact.key == "open":
                assert any(_names(fact.subject, x.observation) for x in moments[: m.t + 1])
    truth = moments[0].truth
    unnamed = [o.name for o in truth.objects if not _names(o.name, moments[0].observation)]
    assert unnamed and not {f.subject for f in moments[0].belief} & set(unnamed)


def test_thoughts_vary_by_seed_and_not_by_variant_or_process(light):
    env, paths = light
    thoughts = {t.id: [f["thought"] for f in ENV_ANNOTATOR.write(LIGHT_SPEC, env, t, a)] for t, a in paths}
    shapes: set[str] = set()
    for (_, actions), said in zip(paths, thoughts.values(), strict=True):
        for action, text in zip(actions, said, strict=True):
            if action.startswith("go to "):
                shapes.add(text.replace(action[len("go to ") :], "{x}").split(". The task")[0])
    assert len(shapes) >= 3, shapes  # several phrasings of one situation
    script = (
        "import json; from evu_programs.export.grounded import ENV_ANNOTATOR;"
        "from evu_programs.testing.lightenv import LIGHT_SPEC as S; e = S.make_env();"
        "print(json.dumps({t.id: [f['thought'] for f in ENV_ANNOTATOR.write(S, e, t, e.expert_actions(t))]"
        " for t in S.tasks('seen')}))"
    )
    for seed in ("0", "4242"):
        env_vars = {**os.environ, "PYTHONHASHSEED": seed}
        out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env_vars,
                             timeout=300, check=True)  # fmt: skip
        assert json.loads(out.stdout) == thoughts


# -- ScienceWorld -------------------------------------------------------------------------------

SW_TASKS = ("find-non-living-thing", "change-the-state-of-matter-of")


@pytest.fixture(scope="module")
def sw_paths(sw_spec, sw_engine):
    tasks = [next(t for t in sw_spec.tasks("train") if t.name == n) for n in SW_TASKS]
    return [(t, sw_engine.expert_actions(t)) for t in tasks]


def test_scienceworld_beliefs_are_said_and_do_not_see_the_future(sw_spec, sw_paths):
    env = sw_spec.make_env()
    facts = env_facts(sw_spec)
    for task, actions in sw_paths:
        fields = ENV_ANNOTATOR.write(sw_spec, env, task, actions)
        assert assert_said_so_far(walk(facts, env, task, actions), fields) > len(actions)
        assert_cut_changes_nothing(sw_spec, env, task, actions, (3, 8, 14, len(actions) - 2))
        assert_thoughts_look_ahead_nowhere(sw_spec, env, task, actions)


def test_scienceworld_look_around_states_doors_and_switches_not_the_freezer_power(sw_spec, sw_paths):
    """The kitchen's `look around` says 'The freezer door is closed.' but nothing of its power
    (the engine has it running), 'a oven, which is turned off. The oven door is closed.' and
    'a stopwatch, which is deactivated.': the belief says exactly that."""
    task, _ = sw_paths[0]
    env = sw_spec.make_env()
    facts = env_facts(sw_spec)
    tracker = BeliefTracker(facts, task, goal="Find the freezer, the oven, the stopwatch and the counter.")
    start = env.reset(task)
    tracker.see(env, facts.truth(env), start.observation)
    for action in ("go to kitchen", "look around"):
        result = env.step(action)
        truth = facts.truth(env)
        tracker.see(env, truth, result.observation)
    freezer = next(o for o in truth.objects if o.name == "freezer")
    assert freezer.on is True and "freezer" in result.observation  # true, yet never said
    belief = format_belief(tracker.belief(env, truth, facts.progress(env, task, truth)))
    clauses = dict(c.split(": ", 1) for c in belief.split("; "))
    assert clauses["at"] == "kitchen"
    assert clauses["freezer"] == "in kitchen, closed"
    assert clauses["oven"] == "in kitchen, closed, off"
    assert clauses["stopwatch"] == "in kitchen, off"
    assert clauses["counter"] == "in kitchen"
    assert "holding" not in clauses  # the starting inventory was never named
    assert "fridge" not in clauses  # neither named by the goal nor acted on
