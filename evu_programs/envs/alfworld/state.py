"""ALFWorld's PDDL facts (textworld's `facts` info, names already demangled) as a `WorldState`.

The agent is "at" the receptacle whose location it stands on (none at the start, in the middle
of the room); an object's parent is the receptacle it is in or on; `opened`/`openable` give
`open`, `isToggled`/`toggleable` give `on`, and isClean/isHot/isCool/isSliced become
properties."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from evu_programs.envs.state import ObjectState, WorldState

__all__ = ["world_state_from_facts"]

_PROPERTIES = {"isclean": "clean", "ishot": "hot", "iscool": "cool", "issliced": "sliced"}


def _atoms(facts: Iterable[Any]) -> list[tuple[str, tuple[str, ...]]]:
    return [(f.name.lower(), tuple(v.name for v in f.arguments)) for f in facts]


def world_state_from_facts(facts: Iterable[Any]) -> WorldState:
    """Build the state from textworld `Proposition`s (predicate name and named arguments)."""
    atoms = _atoms(facts)
    by: dict[str, list[tuple[str, ...]]] = {}
    for name, args in atoms:
        by.setdefault(name, []).append(args)
    receptacle_at = {loc: r for r, loc in by.get("receptacleatlocation", [])}
    agent_loc = next((loc for _, loc in by.get("atlocation", [])), None)
    location = receptacle_at.get(agent_loc) if agent_loc else None
    receptacles = sorted({r for r, _ in by.get("receptacleatlocation", [])})
    openable = {a[0] for a in by.get("openable", [])}
    opened = {a[0] for a in by.get("opened", [])}
    toggleable = {a[0] for a in by.get("toggleable", [])}
    toggled = {a[0] for a in by.get("istoggled", [])}
    held = {o for _, o in by.get("holds", [])}
    parent = {o: r for o, r in by.get("inreceptacle", [])}
    portable = {a[0] for a in by.get("pickupable", [])}
    names = sorted({o for o, _ in by.get("objectatlocation", [])} | held | set(receptacles))
    objects = []
    for name in names:
        props = {word: (name,) in by.get(pred, []) for pred, word in _PROPERTIES.items()}
        objects.append(
            ObjectState(
                name=name,
                parent=parent.get(name),
                relation="in",
                held=name in held,
                portable=name in portable or name in held,
                open=(name in opened) if name in openable else None,
                on=(name in toggled) if name in toggleable else None,
                properties={k: v for k, v in props.items() if v},
            )
        )
    return WorldState(
        env="alfworld", location=location, location_word="at", places=receptacles, objects=objects
    )
