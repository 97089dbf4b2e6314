"""A read-only snapshot of a scene graph (the simulator's node/edge dict), indexed for lookups."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["Snapshot", "HOLDS", "STRUCTURAL_CATEGORIES"]

HOLDS = ("HOLDS_RH", "HOLDS_LH")
#: categories never listed in observations (the agent can still name them)
STRUCTURAL_CATEGORIES = frozenset({"Walls", "Ceiling", "Floor", "Floors", "Characters", "Rooms"})


@dataclass
class Snapshot:
    """Nodes, states and edges of one graph, with the character's id."""

    nodes: dict[int, dict[str, Any]]
    edges: set[tuple[int, str, int]]
    character: int
    out: dict[tuple[int, str], set[int]] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, graph: dict[str, Any]) -> Snapshot:
        """Index a `{"nodes": [...], "edges": [...]}` graph."""
        nodes = {n["id"]: n for n in graph["nodes"]}
        edges = {(e["from_id"], e["relation_type"], e["to_id"]) for e in graph["edges"]}
        out: dict[tuple[int, str], set[int]] = {}
        for a, rel, b in edges:
            out.setdefault((a, rel), set()).add(b)
        character = min(i for i, n in nodes.items() if n["class_name"] == "character")
        return cls(nodes=nodes, edges=edges, character=character, out=out)

    @classmethod
    def overlay(cls, base: Snapshot, state: Any) -> Snapshot:
        """The snapshot of a simulator `EnvironmentState` built on the `base` graph it started from.

        Reads the state's change sets (new nodes, added and removed edges) instead of calling
        its `to_dict()`, which rebuilds all ~5,700 edges (20 ms a step); `tests/envs` checks that
        both give the same snapshot. An edge both added and removed counts as removed, as in
        the simulator's `has_edge`."""
        nodes = dict(base.nodes)
        for node_id, node in state._new_nodes.items():
            nodes[node_id] = node.to_dict()
        added: dict[tuple[int, str], set[int]] = {}
        removed: dict[tuple[int, str], set[int]] = {}
        for source, target in ((state._new_edges_from, added), (state._removed_edges_from, removed)):
            for (a, rel), ids in source.items():
                if ids:
                    target.setdefault((a, rel.name), set()).update(ids)
        out = dict(base.out)
        edges = set(base.edges)
        for key in added.keys() | removed.keys():
            now = (base.out.get(key, set()) | added.get(key, set())) - removed.get(key, set())
            for b in base.out.get(key, set()) - now:
                edges.discard((key[0], key[1], b))
            edges.update((key[0], key[1], b) for b in now)
            if now:
                out[key] = now
            else:
                out.pop(key, None)
        return cls(nodes=nodes, edges=edges, character=base.character, out=out)

    def states(self, node_id: int) -> set[str]:
        """The state names of a node (empty for an unknown id)."""
        node = self.nodes.get(node_id)
        return set(node["states"]) if node else set()

    def related(self, node_id: int, relation: str) -> set[int]:
        """Targets of `relation` edges from `node_id`; "HOLDS" means either hand."""
        if relation == "HOLDS":
            return self.out.get((node_id, HOLDS[0]), set()) | self.out.get((node_id, HOLDS[1]), set())
        return self.out.get((node_id, relation), set())

    def has(self, a: int, relation: str, b: int) -> bool:
        """Whether the edge holds; "HOLDS" is either hand. "REACH" is the simulator's reach
        rule: `a` is next to `b`, or next to something that is next to `b` or that `b` is on."""
        if relation == "REACH":
            near = self.related(a, "CLOSE")
            return b in near or any(b in self.related(c, "CLOSE") or c in self.related(b, "ON") for c in near)
        return b in self.related(a, relation)

    def is_room(self, node_id: int) -> bool:
        """Whether the node is one of the home's rooms."""
        return self.nodes.get(node_id, {}).get("category") == "Rooms"

    def rooms(self) -> list[int]:
        """The room ids, in id order."""
        return sorted(i for i in self.nodes if self.is_room(i))

    def room_of(self, node_id: int) -> int | None:
        """The room a node is in (following INSIDE edges), None if it has none."""
        seen = set()
        current = node_id
        while current not in seen:
            seen.add(current)
            if self.is_room(current):
                return current
            inside = self.related(current, "INSIDE")
            rooms = [i for i in inside if self.is_room(i)]
            if rooms:
                return min(rooms)
            if not inside:
                return None
            current = min(inside)
        return None

    def held(self) -> list[int]:
        """What the character holds, in either hand."""
        return sorted(self.related(self.character, "HOLDS"))

    def container_of(self, node_id: int) -> tuple[str, int] | None:
        """("on", surface) or ("in", container) for an object's non-room support, if any."""
        for rel, word in (("INSIDE", "in"), ("ON", "on")):
            places = sorted(
                i for i in self.related(node_id, rel) if not self.is_room(i) and i != self.character
            )
            if places:
                return word, places[0]
        return None
