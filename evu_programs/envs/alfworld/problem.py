"""Writing a sampled room and task as a PDDL problem of the alfred domain.

Names follow ALFWorld's convention: THOR ids with `-`, `|`, `+`, `.`, `,` spelled out as
`_minus_`, `_bar_`, `_plus_`, `_dot_`, `_comma_` (the engine's demangler reverses this into
"cabinet 1"). Every object class is declared as an `otype` constant and every fixed receptacle
class as an `rtype` constant, as in ALFWorld's problems (the domain refers to some by name).
The goal is ALFWorld's own template for the task type (`goal_library.gdict[...]["pddl"]`).
"""

from __future__ import annotations

import re
from types import ModuleType

from evu_programs.envs.alfworld.rooms import Room, TaskParams

__all__ = ["mangle", "problem_text"]

_SPELLED = {"-": "_minus_", "|": "_bar_", "+": "_plus_", ".": "_dot_", ",": "_comma_"}
_SPELL_RE = re.compile("|".join(re.escape(k) for k in _SPELLED))


def mangle(thor_id: str) -> str:
    """THOR id for PDDL: `Apple|-01.50|+00.90` -> `Apple_bar__minus_01_dot_50_bar__plus_00_dot_90`."""
    return _SPELL_RE.sub(lambda m: _SPELLED[m.group(0)], thor_id)


def _goal(goal_library: ModuleType, params: TaskParams) -> str:
    key = params.task_type + ("_slice" if params.object_sliced else "")
    template = goal_library.gdict[key]["pddl"]
    filled = template.format(
        obj=params.object_target,
        recep=params.parent_target,
        toggle=params.toggle_target,
        mrecep=params.mrecep_target,
    )
    # The library writes types as `?x # type`; the template also closes the `(define`.
    return filled.replace("#", "-").strip()


def problem_text(
    constants: ModuleType, goal_library: ModuleType, room: Room, params: TaskParams, name: str
) -> str:
    """The full `(define (problem ...))` text for `room` with the goal of `params`."""
    static = set(constants.RECEPTACLES) - set(constants.MOVABLE_RECEPTACLES)
    otypes = sorted(set(constants.OBJECTS_SET) - static)
    rtypes = sorted(static)
    abilities = {
        "cleanable": constants.VAL_ACTION_OBJECTS["Cleanable"],
        "heatable": constants.VAL_ACTION_OBJECTS["Heatable"],
        "coolable": constants.VAL_ACTION_OBJECTS["Coolable"],
        "toggleable": constants.VAL_ACTION_OBJECTS["Toggleable"],
        "sliceable": constants.VAL_ACTION_OBJECTS["Sliceable"],
    }
    locations = sorted({room.start} | {r.loc for r in room.receptacles})

    objects = ["agent1 - agent"]
    objects += [f"{mangle(i.thor_id)} - object" for i in room.items]
    objects += [f"{mangle(r.thor_id)} - receptacle" for r in room.receptacles]
    objects += [f"{mangle(loc)} - location" for loc in locations]
    objects += [f"{t}Type - otype" for t in otypes] + [f"{t}Type - rtype" for t in rtypes]

    init: list[str] = []
    for r in room.receptacles:
        rid = mangle(r.thor_id)
        init.append(f"(receptacleType {rid} {r.cls}Type)")
        init.append(f"(receptacleAtLocation {rid} {mangle(r.loc)})")
        if r.cls in constants.OPENABLE_CLASS_LIST:
            init.append(f"(openable {rid})")
    for i in room.items:
        iid = mangle(i.thor_id)
        init.append(f"(objectType {iid} {i.cls}Type)")
        init.append(f"(inReceptacle {iid} {mangle(i.recep.thor_id)})")
        init.append(f"(objectAtLocation {iid} {mangle(i.recep.loc)})")
        if i.cls not in constants.VAL_ACTION_OBJECTS["Toggleable"]:
            init.append(f"(pickupable {iid})")
        if i.cls in constants.MOVABLE_RECEPTACLES_SET:
            init.append(f"(isReceptacleObject {iid})")
        init += [f"({pred} {iid})" for pred, classes in abilities.items() if i.cls in classes]
    rclasses = sorted({r.cls for r in room.receptacles})
    iclasses = sorted({i.cls for i in room.items})
    for rc in rclasses:
        held = constants.VAL_RECEPTACLE_OBJECTS.get(rc, ())
        init += [f"(canContain {rc}Type {ic}Type)" for ic in iclasses if ic in held]
    init.append(f"(atLocation agent1 {mangle(room.start)})")

    pad = "\n        "
    return (
        f"(define (problem {name})\n    (:domain alfred)\n    (:objects{pad}"
        + pad.join(objects)
        + f"\n    )\n    (:init{pad}"
        + pad.join(init)
        + "\n    )\n    "
        + _goal(goal_library, params)
        + "\n"
    )
