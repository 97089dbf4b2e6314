"""The light env's facts, for grounded annotation and belief checks in tiny tests
(see `evu_programs.envs.facts`; registered as env "light" in `evu_programs.export.grounded`).

The truth is the env's own small state. The agent perceives the objects an observation names and
is told what it says about them: `look` (and arriving in a room) gives each thing of the room with
its container's open/closed word and what open containers hold; `open`, `drop` and `put` say
where things now are."""

from __future__ import annotations

import re
from typing import Any

from evu_programs.envs.base import Task, TextEnv
from evu_programs.envs.facts import AGENT, Fact, listed, named_in
from evu_programs.envs.state import ObjectState, WorldState
from evu_programs.envs.text import normalise
from evu_programs.errors import EvuError
from evu_programs.testing.lightenv import ROOMS

__all__ = ["FACTS", "LightFacts"]

_ACTIONS = [
    (re.compile(r"go to (.+)"), lambda m, here: [Fact(AGENT, "at", m[1])]),
    (re.compile(r"take (.+)"), lambda m, here: [Fact(AGENT, "holding", m[1])]),
    (re.compile(r"drop (.+)"), lambda m, here: [Fact(m[1], "in", here)] if here else []),
    (re.compile(r"open (.+)"), lambda m, here: [Fact(m[1], "open", "open")]),
    (re.compile(r"put (.+) in (.+)"), lambda m, here: [Fact(m[1], "in", m[2])]),
]


_LOOK = re.compile(r"You are in the (\w+)\. You see (.+?)\.?$")
_ITEM = re.compile(r"(\w+)(?: \((open|closed)\))?(?: in the (\w+))?")
_OPENED = re.compile(r"You open the (\w+)\. It holds (.+?)\.")
_PLACED = re.compile(r"You (?:drop|put) the (\w+) in the (\w+)\.")


def _read(observation: str) -> list[Fact]:
    """The object facts a light-env observation states."""
    out: list[Fact] = []
    look = _LOOK.search(observation)
    if look and look[2] != "nothing of note":
        for item in listed(look[2]):
            match = _ITEM.fullmatch(item)
            if match:
                out.append(Fact(match[1], "in", match[3] or look[1]))
                if match[2]:
                    out.append(Fact(match[1], "open", match[2]))
    opened = _OPENED.search(observation)
    if opened:
        out.append(Fact(opened[1], "open", "open"))
        out += [Fact(o, "in", opened[1]) for o in listed(opened[2])]
    out += [Fact(m[1], "in", m[2]) for m in _PLACED.finditer(observation)]
    return out


def _state(env: TextEnv) -> tuple[Any, Task]:
    state, task = getattr(env, "_state", None), getattr(env, "_task", None)
    if state is None or task is None:
        raise EvuError("grounded light-env facts need a reset LightEnv")
    return state, task


class LightFacts:
    """`EnvFacts` for `evu_programs.testing.lightenv`."""

    env = "light"
    lists_everything_seen = True

    def truth(self, env: TextEnv) -> WorldState:
        state, _ = _state(env)
        objects = [
            ObjectState(name=c, room=r, portable=False, open=c in state.opened)
            for c, r in state.containers.items()
        ]
        for o, where in state.where.items():
            held = where == "inventory"
            boxed = where in state.containers
            room = state.containers[where] if boxed else (state.room if held else where)
            objects.append(ObjectState(name=o, room=room, parent=where if boxed else None, held=held))
        return WorldState(env="light", location=state.room, places=list(ROOMS), objects=objects)

    def perceived(self, env: TextEnv, truth: WorldState, observation: str) -> set[str]:
        return named_in(observation, {o.name for o in truth.objects})

    def stated(self, env: TextEnv, truth: WorldState, observation: str) -> list[Fact]:
        return _read(observation)

    def expected(self, action: str, before: WorldState) -> list[Fact]:
        text = normalise(action.strip(" ."))
        for pattern, effect in _ACTIONS:
            match = pattern.fullmatch(text)
            if match:
                return effect(match, before.location)
        return []

    def progress(self, env: TextEnv, task: Task, state: WorldState) -> list[str]:
        light, _ = _state(env)
        data = task.data
        where = {o.name: o for o in state.objects}
        out = []
        for target in data.get("targets", []):
            obj = where.get(target)
            if obj is None:
                continue
            if task.name == "stash" and obj.parent == data.get("container"):
                out.append(f"{target} is in {obj.parent}")
            elif (
                task.name == "fetch" and not obj.held and obj.parent is None and obj.room == data.get("room")
            ):
                out.append(f"{target} is in {obj.room}")
            elif task.name == "examine" and target in light.examined:
                out.append(f"{target} is examined")
        return out


FACTS = LightFacts()
