"""A VirtualHome scene graph, as the agent can see it, as a `WorldState`.

Objects in scope are the ones the agent sees (the simulator's visibility helper) and the ones
it holds, named as observations name them; walls and floors are no object's holder.
OPEN/CLOSED and ON/OFF node states become the `open` and `on` flags."""

from __future__ import annotations

from evu_programs.envs.state import ObjectState, WorldState
from evu_programs.envs.virtualhome.graph import Snapshot
from evu_programs.envs.virtualhome.naming import Namer
from evu_programs.envs.virtualhome.observe import listable

__all__ = ["world_state_from_graph"]


def _flag(states: set[str], yes: str, no: str) -> bool | None:
    if yes in states:
        return True
    return False if no in states else None


def world_state_from_graph(now: Snapshot, namer: Namer, visible: set[int]) -> WorldState:
    """Where the character is, what it holds, and the visible objects with placement and states."""
    held = set(now.held())
    objects = []
    for node_id in sorted(visible | held):
        if not listable(now, node_id) or node_id == now.character:
            continue
        states = now.states(node_id)
        room = now.room_of(node_id)
        where = now.container_of(node_id)
        where = where if where and listable(now, where[1]) else None  # not "on the wall 18"
        objects.append(
            ObjectState(
                name=namer.label(node_id),
                room=namer.label(room) if room is not None else None,
                parent=namer.label(where[1]) if where else None,
                relation=where[0] if where else "in",
                held=node_id in held,
                portable=node_id in held or "GRABBABLE" in now.nodes[node_id].get("properties", ()),
                open=_flag(states, "OPEN", "CLOSED"),
                on=_flag(states, "ON", "OFF"),
            )
        )
    here = now.room_of(now.character)
    return WorldState(
        env="virtualhome",
        location=namer.label(here) if here is not None else None,
        places=[namer.label(r) for r in now.rooms()],
        objects=objects,
    )
