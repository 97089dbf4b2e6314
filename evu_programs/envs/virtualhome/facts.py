"""VirtualHome's facts for grounded annotation and belief checks (see `evu_programs.envs.facts`).

The true state is the scene graph read in full (`world_state_from_graph` over every node, not
only the visible ones). The agent perceives the objects that the simulator's visibility helper
shows it (`Episode.visible`: its room's objects outside closed containers) or that it holds, as
far as an observation names them (a kind seen more than three times is listed as `6 × drawing
(e.g. drawing 4)`: only drawing 4 is named). It is told what the observation's words say: an
object's state words in brackets (`microwave (off, open)`, `mug (on table 2)`), that a thing
listed without a place is in the agent's room, and the change sentences (`The computer 2 is
now on.`, `The mug is now on the table 2.`). Progress phrases are the annotated node and edge goals that hold
(in the words of `VirtualHomeEnv.conditions`, e.g. `computer 2 is on`); the goals derived from
a program's final graph give none."""

from __future__ import annotations

import re
from dataclasses import replace
from typing import Any

from evu_programs.envs.base import Task, TextEnv
from evu_programs.envs.facts import AGENT, Fact, named_in
from evu_programs.envs.state import WorldState
from evu_programs.envs.text import normalise
from evu_programs.envs.virtualhome.observe import listable
from evu_programs.envs.virtualhome.state import world_state_from_graph
from evu_programs.errors import EvuError

__all__ = ["FACTS", "VirtualHomeFacts"]

_WALK = re.compile(r"(?:walk|run|go) to (.+)|find (.+)")
_ACTIONS = [
    (re.compile(r"(?:grab|pick up|take) (.+)"), lambda m: [Fact(AGENT, "holding", m[1])]),
    (re.compile(r"open (.+)"), lambda m: [Fact(m[1], "open", "open")]),
    (re.compile(r"close (.+)"), lambda m: [Fact(m[1], "open", "closed")]),
    (re.compile(r"(?:put|place) (.+) on (.+)"), lambda m: [Fact(m[1], "on", m[2])]),
    (re.compile(r"put (.+) (?:in|into|inside) (.+)"), lambda m: [Fact(m[1], "in", m[2])]),
    (re.compile(r"(?:switch|turn) on (.+)"), lambda m: [Fact(m[1], "power", "on")]),
    (re.compile(r"(?:switch|turn) off (.+)"), lambda m: [Fact(m[1], "power", "off")]),
]


_STATE = {
    "open": ("open", "open"),
    "closed": ("open", "closed"),
    "on": ("power", "on"),
    "off": ("power", "off"),
}
_LISTS = re.compile(r"(?:You see|Next to you|You now see): ([^\n]*)")
_NOW = re.compile(r"The (.+?) is now (.+?)\.(?:\s|$)")


def _words(name: str, words: list[str]) -> list[Fact]:
    """Facts from an object's state words: 'open', 'off', 'on table 2', 'in cupboard'."""
    out = []
    for word in words:
        place = re.fullmatch(r"(on|in) (?:the )?(.+)", word)
        if place:
            out.append(Fact(name, place[1], place[2]))
        elif word in _STATE:
            key, value = _STATE[word]
            out.append(Fact(name, key, value))
    return out


def _read(observation: str, names: set[str], room: str | None) -> list[Fact]:
    """The object facts a VirtualHome observation states about `names` (`room`: the agent's,
    when the observation names it)."""
    out: list[Fact] = []
    listings = " | ".join(m[1] for m in _LISTS.finditer(observation))
    for name in sorted(names, key=len, reverse=True):
        n = re.escape(name)
        placed = False
        for m in re.finditer(rf"(?<![\w-]){n}(?![\w-])(?: \(([^)]*)\))?", listings):
            facts = _words(name, [w.strip() for w in (m[1] or "").split(",")])
            placed = placed or any(f.key in ("in", "on") for f in facts)
            out += facts
        if not placed and room and named_in(listings, {name}):
            out.append(Fact(name, "in", room))
    for m in _NOW.finditer(observation):
        if m[1] in names:
            out += _words(m[1], [w.strip() for w in m[2].split(" and ")])
    return out


def _episode(env: TextEnv) -> Any:
    episode = getattr(env, "episode", None)
    if episode is None:
        raise EvuError("grounded VirtualHome facts need the live env (VirtualHomeEnv)")
    return episode


class VirtualHomeFacts:
    """`EnvFacts` for VirtualHome programs."""

    env = "virtualhome"
    lists_everything_seen = False

    def truth(self, env: TextEnv) -> WorldState:
        ep = _episode(env)
        return world_state_from_graph(ep.now, ep.scene.namer, set(ep.now.nodes))

    def perceived(self, env: TextEnv, truth: WorldState, observation: str) -> set[str]:
        ep = _episode(env)
        ids = ep.visible | set(ep.now.held())
        shown = {ep.scene.namer.label(i) for i in ids if listable(ep.now, i) and i != ep.now.character}
        return named_in(observation, shown)

    def stated(self, env: TextEnv, truth: WorldState, observation: str) -> list[Fact]:
        here = truth.location if truth.location and named_in(observation, {truth.location}) else None
        return _read(observation, self.perceived(env, truth, observation), here)

    def expected(self, action: str, before: WorldState) -> list[Fact]:
        text = normalise(action)
        walk = _WALK.fullmatch(text)
        if walk:
            target = walk[1] or walk[2]
            if target in before.places:
                return [Fact(AGENT, "at", target)]
            room = next((o.room for o in before.objects if o.name == target and o.room), None)
            return [Fact(AGENT, "at", room)] if room else []
        for pattern, effect in _ACTIONS:
            match = pattern.fullmatch(text)
            if match:
                return effect(match)
        return []

    def progress(self, env: TextEnv, task: Task, state: WorldState) -> list[str]:
        ep = _episode(env)
        goals, namer, me = ep.scene.checker, ep.scene.namer, ep.now.character
        if not hasattr(goals, "nodes"):  # derived goals: no per-goal words
            return []

        def label(i: int) -> str:
            return "you" if i == me else namer.label(i)

        met = [("nodes", g) for g in goals.nodes if goals.node_met(ep.now, g)]
        met += [("edges", g) for g in goals.edges if goals.edge_met(ep.now, g)]
        # each goal in the env's own words: the goal set narrowed to that one goal, described
        return [
            replace(goals, **{"nodes": (), "edges": (), "actions": (), kind: (g,)}).describe(label)[0]
            for kind, g in met
        ]


FACTS = VirtualHomeFacts()
