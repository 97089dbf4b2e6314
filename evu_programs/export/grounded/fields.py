"""`EnvAnnotator`: every non-action field of an expert step, written from what the agent knows.

It plays the expert path once (`walk`) and writes, for each step t, one text per field name,
whatever the variant (so a field two variants share is the same text in both). Every field but
`plan` reads only the goal, the observations up to t, the actions before t and a_t itself (the
action being decided), so cutting the path after step t leaves steps 0..t byte-identical:

- `belief_state` / `current_state`: the belief at t (`BeliefTracker`: what observations said,
  kept while true), in the fact format of `evu_programs.envs.facts`;
- `expectation`: what a_{t-1} should have done, from its meaning and what was known before it
  (`EnvFacts.expected`);
- `verification`: `confirmed` or `contradicted`, then what differs and what was newly learnt;
- `thought`: a short reason for a_t in one of several phrasings per situation
  (`evu_programs.export.grounded.thoughts`): no plan, step number or plan length, and not the
  expected effect;
- `hypothetical_action` (a_t) and `predicted_state`: the effect a_t should have, judged like an
  expectation from what is known at t (never read from the true next state);
- `reflection` (and `reflection_1`): what is done and the next action, naming no remaining path
  and no count; `reflection_2`: the believed facts about the agent and what a_t names;
  `reflection_3`: the next action; `restated_observation`: o_t on one line;
- `internal_state` (MEM1's): the belief, the task progress and the thought, in one note;
- `plan` (first step only): the expert path, numbered. It is the one forward-looking field: a
  plan-and-act agent's own plan."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from evu_programs.envs.base import EnvSpec, Task, TextEnv
from evu_programs.envs.facts import AGENT, TASK, EnvFacts, Fact, format_belief, holds, named_in
from evu_programs.export.grounded.registry import env_facts
from evu_programs.export.grounded.thoughts import refused, thought
from evu_programs.export.grounded.tracker import Moment, walk

__all__ = ["EnvAnnotator", "ENV_ANNOTATOR", "FIELDS"]

#: The fields this annotator writes (every built-in variant's non-action fields).
FIELDS = (
    "belief_state", "expectation", "verification", "restated_observation", "reflection",
    "reflection_1", "reflection_2", "reflection_3", "current_state", "hypothetical_action",
    "predicted_state", "thought", "plan", "internal_state",
)  # fmt: skip


def _one_line(text: str) -> str:
    return " ".join((text or "").split())


def _expected(facts: EnvFacts, prev: Moment, action: str) -> list[Fact]:
    """The effect `action` should have, judged from what was known when it was taken."""
    return facts.expected(action, prev.known)


def _expectation(facts: EnvFacts, prev: Moment | None, action: str) -> str:
    if prev is None:
        return "No action yet: the first observation shows where the task starts."
    expected = _expected(facts, prev, action)
    if not expected:
        return f"'{action}' should leave the agent and every object as they were."
    return f"After '{action}': {format_belief(expected)}"


def _verification(facts: EnvFacts, prev: Moment | None, now: Moment, action: str) -> str:
    if prev is None:
        return "confirmed: the task has started; nothing was expected yet."
    expected = _expected(facts, prev, action)
    failed = [f for f in expected if not holds(f, now.truth, now.progress)]
    new = [f for f in now.belief if f not in set(prev.belief) and f not in expected]
    if not failed and not refused(now):
        head = (
            f"confirmed: {format_belief(expected)}" if expected else "confirmed: nothing changed, as expected"
        )
        seen = format_belief([f for f in new if f.subject != TASK])
        done = ", ".join(f.value for f in new if f.subject == TASK)
        return head + (f"; also: {seen}" if seen else "") + (f"; now done: {done}" if done else "")
    said = f"the env said '{_one_line(now.observation)}'"
    if not failed:
        return f"contradicted: {said}"
    keys = {(f.subject, f.key) for f in failed}
    actual = [f for f in now.belief if (f.subject, f.key) in keys]
    instead = f"; instead {format_belief(actual)}" if actual else ""
    return f"contradicted: expected {format_belief(failed)}, but {said}{instead}"


def _step_fields(
    facts: EnvFacts, moments: list[Moment], actions: Sequence[str], t: int, task_id: str
) -> dict[str, str]:
    now, prev = moments[t], moments[t - 1] if t else None
    action = actions[t]
    belief = format_belief(now.belief)
    predicted = format_belief(facts.expected(action, now.known)) or "no visible change"
    done = [f.value for f in now.belief if f.subject == TASK]
    progress = f"done: {', '.join(done)}" if done else "nothing of the task is done yet"
    named = {n.lower() for n in named_in(action, {o.name for o in now.truth.objects})}
    needed = [f for f in now.belief if f.subject == AGENT or f.subject.lower() in named]
    last = actions[t - 1] if t else None
    reflection = f"{progress}; next: {action}."
    reason = thought(task_id, now, prev, action)
    return {
        "observation": now.observation,  # checked by the program against its own play
        "belief_state": belief,
        "current_state": belief,
        "expectation": _expectation(facts, prev, last or ""),
        "verification": _verification(facts, prev, now, last or ""),
        "restated_observation": f"The environment reports: {_one_line(now.observation)}",
        "thought": reason,
        "internal_state": f"{belief or 'nothing known yet'}. {progress}. {reason}",
        "hypothetical_action": action,
        "predicted_state": predicted,
        "plan": "; ".join(f"{i + 1}. {a}" for i, a in enumerate(actions)),
        "reflection": reflection,
        "reflection_1": reflection,
        "reflection_2": f"What the next action needs: {format_belief(needed) or 'nothing known yet'}.",
        "reflection_3": f"So the next action is {action}.",
    }


class EnvAnnotator:
    """A `FieldWriter` (see `evu_programs.program.annotate`) for every env with `EnvFacts`."""

    name = "env"

    def __deepcopy__(self, memo: dict[int, Any]) -> EnvAnnotator:
        return self  # stateless: copies of a program share it

    def write(
        self, spec: EnvSpec, env: TextEnv, task: Task, actions: Sequence[str]
    ) -> list[Mapping[str, str]]:
        """Play `actions` on `env` and write every field of each step played."""
        facts = env_facts(spec)
        moments = walk(facts, env, task, actions)
        played = list(actions[: len(moments) - 1])
        return [_step_fields(facts, moments, played, t, task.id) for t in range(len(played))]


ENV_ANNOTATOR = EnvAnnotator()
