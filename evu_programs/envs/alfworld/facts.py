"""ALFWorld's facts for grounded annotation and belief checks (see `evu_programs.envs.facts`).

The true state is the game's PDDL facts (`AlfworldEnv.world_state`, which holds every object).
The agent perceives the objects an observation names. What it is told comes from the engine's
sentences (its grammar file's feedback texts): `On the R, you see ...` / `In it, you see ...`
(where things are), `The R is open` / `closed`, `You move the O to the R`, `You heat/cool/clean
the O using the R` (`hot`, `cool`, `clean`), `You sliced the O`, `You turn on/off the O`. A lamp
seen on a table has no on/off in the belief until it is switched. Progress phrases come from
the game's `traj_data.json` (`task_type`, `pddl_params`): e.g. for a heat task `plate is hot`
and `hot plate is in countertop`."""

from __future__ import annotations

import json
import re
from functools import lru_cache
from pathlib import Path
from typing import Any

from evu_programs.envs.base import Task, TextEnv
from evu_programs.envs.facts import AGENT, Fact, listed, named_in
from evu_programs.envs.state import ObjectState, WorldState
from evu_programs.envs.text import normalise
from evu_programs.errors import EvuError

__all__ = ["FACTS", "AlfworldFacts"]

_VERBS = {"heat": "hot", "cool": "cool", "clean": "clean", "slice": "sliced"}
_ACTIONS = [
    (re.compile(r"go to (.+)"), lambda m: [Fact(AGENT, "at", m[1])]),
    (re.compile(r"open (.+)"), lambda m: [Fact(m[1], "open", "open")]),
    (re.compile(r"close (.+)"), lambda m: [Fact(m[1], "open", "closed")]),
    (re.compile(r"take (.+) from (.+)"), lambda m: [Fact(AGENT, "holding", m[1])]),
    (re.compile(r"(?:move|put) (.+) (?:to|in|on|in/on) (.+)"), lambda m: [Fact(m[1], "in", m[2])]),
    (re.compile(r"(heat|cool|clean|slice) (.+) with (.+)"), lambda m: [Fact(m[2], "is", _VERBS[m[1]])]),
    (re.compile(r"(?:use|toggle) (.+)"), lambda m: [Fact(m[1], "power", "on")]),
]
_SAID_VERBS = {"heat": "hot", "cool": "cool", "clean": "clean"}
_SEE_ON = re.compile(r"(?:On|In) the ([^,.]+?), you see (.+?)\.(?:\s|$)")
_SEE_IN = re.compile(r"The ([^.]+?) is open\. In it, you see (.+?)\.(?:\s|$)")
_SAID = [
    (re.compile(r"The ([^.]+?) is (open|closed)\."), lambda m: [Fact(m[1], "open", m[2])]),
    (re.compile(r"You open the ([^.]+?)\."), lambda m: [Fact(m[1], "open", "open")]),
    (re.compile(r"You close the ([^.]+?)\."), lambda m: [Fact(m[1], "open", "closed")]),
    (
        re.compile(r"You (?:move|put) the ([^.]+?) (?:to|in|on) the ([^.]+?)\."),
        lambda m: [Fact(m[1], "in", m[2])],
    ),
    (
        re.compile(r"You (heat|cool|clean) the ([^.]+?) using the [^.]+?\."),
        lambda m: [Fact(m[2], "is", _SAID_VERBS[m[1]])],
    ),
    (re.compile(r"You sliced the ([^.]+?) with the [^.]+?\."), lambda m: [Fact(m[1], "is", "sliced")]),
    (re.compile(r"You turn (on|off) the ([^.]+?)\."), lambda m: [Fact(m[2], "power", m[1])]),
]


def _read(observation: str) -> list[Fact]:
    """The object facts an ALFWorld observation states, in the engine's own sentences."""
    out: list[Fact] = []
    for pattern in (_SEE_ON, _SEE_IN):
        for match in pattern.finditer(observation):
            out += [Fact(o, "in", match[1]) for o in listed(match[2])]
    for pattern, said in _SAID:
        for match in pattern.finditer(observation):
            out += said(match)
    return out


_PROGRESS = {
    "pick_and_place_simple": ("{o} is in {p}",),
    "look_at_obj_in_light": ("holding {o}", "{t} is on"),
    "pick_clean_then_place_in_recep": ("{o} is clean", "clean {o} is in {p}"),
    "pick_heat_then_place_in_recep": ("{o} is hot", "hot {o} is in {p}"),
    "pick_cool_then_place_in_recep": ("{o} is cool", "cool {o} is in {p}"),
    "pick_two_obj_and_place": ("one {o} is in {p}", "two {o} are in {p}"),
}


def _kind(name: str | None) -> str:
    """'countertop 1' -> 'countertop'."""
    return re.sub(r"\s+\d+$", "", name or "")


@lru_cache(maxsize=256)
def _params(game_file: str) -> tuple[str, dict[str, Any]]:
    path = Path(game_file).parent / "traj_data.json"
    try:
        traj = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise EvuError(f"cannot read {path}: {exc}") from None
    return str(traj.get("task_type", "")), dict(traj.get("pddl_params") or {})


class AlfworldFacts:
    """`EnvFacts` for ALFWorld games."""

    env = "alfworld"
    lists_everything_seen = True

    def truth(self, env: TextEnv) -> WorldState:
        read = getattr(env, "world_state", None)
        if not callable(read):
            raise EvuError("this ALFWorld env shows no state (world_state)")
        return read()

    def perceived(self, env: TextEnv, truth: WorldState, observation: str) -> set[str]:
        return named_in(observation, {o.name for o in truth.objects})

    def stated(self, env: TextEnv, truth: WorldState, observation: str) -> list[Fact]:
        return _read(observation)

    def expected(self, action: str, before: WorldState) -> list[Fact]:
        text = normalise(action)
        for pattern, effect in _ACTIONS:
            match = pattern.fullmatch(text)
            if match:
                return effect(match)
        return []

    def progress(self, env: TextEnv, task: Task, state: WorldState) -> list[str]:
        game = task.data.get("game_file")
        if not game:
            return []
        task_type, params = _params(str(game))
        phrases = _PROGRESS.get(task_type or (task.task_type or ""), ())
        o = str(params.get("object_target") or "").lower()
        p = str(params.get("parent_target") or "").lower()
        t = str(params.get("toggle_target") or "").lower()
        if not o:
            return []
        mine = [x for x in state.objects if _kind(x.name) == o]
        placed = [x for x in mine if not x.held and _kind(x.parent) == p]
        done = {
            f"{o} is in {p}": bool(placed),
            f"holding {o}": any(x.held for x in mine),
            f"{t} is on": any(_kind(x.name) == t and x.on for x in state.objects),
            f"one {o} is in {p}": len(placed) >= 1,
            f"two {o} are in {p}": len(placed) >= 2,
        }
        for prop in ("clean", "hot", "cool"):
            done[f"{o} is {prop}"] = any(_has(x, prop) for x in mine)
            done[f"{prop} {o} is in {p}"] = any(_has(x, prop) for x in placed)
        return [phrase for phrase in (f.format(o=o, p=p, t=t) for f in phrases) if done.get(phrase)]


def _has(obj: ObjectState, prop: str) -> bool:
    return bool(obj.properties.get(prop))


FACTS = AlfworldFacts()
