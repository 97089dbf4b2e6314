"""ScienceWorld's facts for grounded annotation and belief checks (see `evu_programs.envs.facts`).

The true state is the engine's object tree read in full (`full_world_state`: unlike the probes'
`world_state`, what closed containers hold is included, so a fact about an apple seen in the
fridge stays checkable once the fridge is shut). The agent perceives the objects of its room (and
of its inventory) that an observation names. It is told: where a named thing is when the same
observation names its holder or room (a `look around` names the room and every holder:
`On the counter is: a bowl (containing a red apple)`), `The X door is open/closed` and
`The X is now open/closed`, `a X, which is turned on/off` (or `activated`/`deactivated`) and
`The X is now activated/...`. A freezer, whose text never says it runs, has no on/off in the
belief. Progress phrases are the engine's sequential subgoals marked
done (`get_goal_progress`), e.g. `focus on instrument`."""

from __future__ import annotations

import re
from typing import Any

from evu_programs.envs.base import Task, TextEnv
from evu_programs.envs.facts import AGENT, Fact, named_in
from evu_programs.envs.scienceworld.state import world_state_from_tree
from evu_programs.envs.state import WorldState
from evu_programs.envs.text import normalise
from evu_programs.errors import EvuError

__all__ = ["FACTS", "ScienceWorldFacts", "full_world_state", "sequential_subgoals"]

_INVENTORY = re.compile(r"\s+in (?:the )?inventory$")
_ACTIONS = [
    (re.compile(r"(?:go|teleport) to (.+)"), lambda m: [Fact(AGENT, "at", m[1])]),
    (re.compile(r"open door to .+|close door to .+"), lambda m: []),  # doors are open (easy)
    (re.compile(r"open (.+)"), lambda m: [Fact(m[1], "open", "open")]),
    (re.compile(r"close (.+)"), lambda m: [Fact(m[1], "open", "closed")]),
    (re.compile(r"activate (.+)"), lambda m: [Fact(m[1], "power", "on")]),
    (re.compile(r"deactivate (.+)"), lambda m: [Fact(m[1], "power", "off")]),
    (re.compile(r"pick up (.+)"), lambda m: [Fact(AGENT, "holding", m[1])]),
    (re.compile(r"move (.+) to (.+)"), lambda m: [Fact(m[1], "in", m[2])]),
    (re.compile(r"(?:drop|put down) (.+)"), lambda m: [Fact(m[1], "in", _HERE)]),
]
_HERE = "\x00here"  # where the agent acts, filled in by `expected`
_POWER = {
    "turned on": "on",
    "activated": "on",
    "on": "on",
    "turned off": "off",
    "deactivated": "off",
    "off": "off",
}
_POWER_WORDS = "turned on|turned off|activated|deactivated|on|off"
_SUBGOAL = re.compile(r"^\s*\d+\s+(true|false)\s+\S+\s+(.+?)\s*$")


def full_world_state(tree: dict[str, Any]) -> WorldState:
    """Rooms, the agent's room and every object with its room, holder and open/on state,
    also inside closed containers (the parts observations never name are left out)."""
    return world_state_from_tree(tree, inside_closed=True)


def sequential_subgoals(report: str) -> list[tuple[str, bool]]:
    """(description, done) of each sequential subgoal in the engine's goal-progress report."""
    out: list[tuple[str, bool]] = []
    inside = False
    for line in report.splitlines():
        if line.startswith("Sequential Subgoals"):
            inside = True
        elif line.startswith("Unordered"):
            inside = False
        elif inside:
            match = _SUBGOAL.match(line)
            if match:
                out.append((normalise(match[2].replace(",", " ")), match[1] == "true"))
    return out


def _bare(name: str) -> str:
    """'thermometer in inventory' -> 'thermometer' (how actions name a carried object)."""
    return _INVENTORY.sub("", name)


def _said(name: str, observation: str) -> list[Fact]:
    """The open/closed and on/off facts `observation` states about `name`."""
    n = re.escape(name)
    text = observation.lower()
    out: list[Fact] = []
    for pattern in (
        rf"(?<![\w-])the {n} door is (open|closed)\b",
        rf"(?<![\w-])the {n} is now (open|closed)\b",
    ):
        out += [Fact(name, "open", m[1]) for m in re.finditer(pattern, text)]
    for pattern in (
        rf"(?:^|[\s(])(?:an?|the) {n}, which is ({_POWER_WORDS})\b",
        rf"(?<![\w-])the {n} is now ({_POWER_WORDS})\b",
    ):
        out += [Fact(name, "power", _POWER[m[1]]) for m in re.finditer(pattern, text)]
    return out


def _engine(env: TextEnv) -> Any:
    engine = getattr(env, "engine", None)
    if engine is None:
        raise EvuError("grounded ScienceWorld facts need the live engine (ScienceWorldTextEnv)")
    return engine


class ScienceWorldFacts:
    """`EnvFacts` for ScienceWorld (tasks loaded with any simplification)."""

    env = "scienceworld"
    lists_everything_seen = False

    def truth(self, env: TextEnv) -> WorldState:
        return full_world_state(_engine(env).getObjectTree())

    def perceived(self, env: TextEnv, truth: WorldState, observation: str) -> set[str]:
        here = [o.name for o in truth.objects if o.held or o.room == truth.location]
        return named_in(observation, here)

    def stated(self, env: TextEnv, truth: WorldState, observation: str) -> list[Fact]:
        out: list[Fact] = []
        named = self.perceived(env, truth, observation)
        for obj in truth.objects:
            if obj.name not in named:
                continue
            holder = obj.parent or obj.room
            if not obj.held and holder and named_in(observation, {holder}):
                out.append(Fact(obj.name, obj.relation if obj.parent else "in", holder))
            out += _said(obj.name, observation)
        return out

    def expected(self, action: str, before: WorldState) -> list[Fact]:
        text = normalise(action)
        here = before.location or ""
        for pattern, effect in _ACTIONS:
            match = pattern.fullmatch(text)
            if match:
                facts = [Fact(_bare(f.subject), f.key, _bare(f.value)) for f in effect(match)]
                kept = [f for f in facts if here or f.value != _HERE]
                return [f._replace(value=here) if f.value == _HERE else f for f in kept]
        return []

    def progress(self, env: TextEnv, task: Task, state: WorldState) -> list[str]:
        return [text for text, done in sequential_subgoals(_engine(env).get_goal_progress()) if done]


FACTS = ScienceWorldFacts()
