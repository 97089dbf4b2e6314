"""Names of graph objects as a person would write them, and back from names to graph ids.

A class name such as `kitchen_counter` is shown as "kitchen counter"; a handful of run-together
or prefixed class names get a plainer form ("tvstand" -> "tv stand", "food_egg" -> "egg").
When the home holds several objects of one class they are numbered in id order ("chair 1",
"chair 2"); a bare name ("chair") means the nearest one (see `Namer.resolve`), and a name may
start with a room ("kitchen table", "bathroom sink"). Everyday words for a few classes are
accepted too ("fridge" for the freezer, "kitchen" for the dining room).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable
from typing import Any

__all__ = ["ALIASES", "display_name", "normalise_phrase", "Namer"]

_OVERRIDES = {
    "tvstand": "tv stand",
    "closetdrawer": "closet drawer",
    "ceilinglamp": "ceiling lamp",
    "walllamp": "wall lamp",
    "tablelamp": "table lamp",
    "wallshelf": "wall shelf",
    "cpuscreen": "computer screen",
    "powersocket": "power socket",
    "photoframe": "photo frame",
    "coffe_maker": "coffee maker",
    "dishrack": "dish rack",
    "mousepad": "mouse pad",
    "trashcan": "trash can",
    "stovefan": "stove fan",
    "creditcard": "credit card",
    "hands_both": "hands",
    "food_food": "food",
}
_PREFIXES = ("food_", "clothes_", "instrument_")

#: Everyday words -> class names they may stand for (used only when no class has that name).
ALIASES: dict[str, tuple[str, ...]] = {
    "fridge": ("freezer",),
    "refrigerator": ("freezer",),
    "tv": ("television",),
    "sofa": ("couch",),
    "kitchen": ("dining_room",),
    "living room": ("home_office",),
    "office": ("home_office",),
    "remote": ("remote_control",),
    "glass": ("water_glass", "drinking_glass"),
    "mug": ("coffee_cup", "cup"),
    "lamp": ("tablelamp", "floor_lamp", "walllamp", "ceilinglamp"),
    "cabinet": ("kitchen_cabinet", "bathroom_cabinet", "cupboard"),
    "counter": ("kitchen_counter", "bathroom_counter"),
    "tap": ("faucet",),
    "laptop computer": ("laptop",),
    "toothpaste": ("tooth_paste",),
}
_ARTICLES = re.compile(r"^(?:the|a|an|my|your|some)\s+")
_NUMBERED = re.compile(r"^(?P<name>.+?)\s*(?:#|no\.?\s*)?(?P<number>\d+)$")


def display_name(class_name: str) -> str:
    """The everyday form of a graph class name."""
    if class_name in _OVERRIDES:
        return _OVERRIDES[class_name]
    for prefix in _PREFIXES:
        if class_name.startswith(prefix) and len(class_name) > len(prefix):
            return class_name[len(prefix) :].replace("_", " ")
    return class_name.replace("_", " ")


def normalise_phrase(text: str) -> str:
    """Lower case, single spaces, no surrounding quotes, articles or final full stop."""
    text = text.strip().strip("`'\"").strip().rstrip(".!").strip().lower().replace("_", " ")
    text = re.sub(r"\s+", " ", text)
    return _ARTICLES.sub("", text)


class Namer:
    """Labels for the objects of one scene graph, and name -> candidate id lookup."""

    def __init__(self, nodes: Iterable[dict[str, Any]]):
        self.class_of: dict[int, str] = {}
        self.instances: dict[str, list[int]] = {}  # class name -> ids in id order
        self.room_classes: set[str] = set()
        for node in sorted(nodes, key=lambda n: n["id"]):
            self.class_of[node["id"]] = node["class_name"]
            self.instances.setdefault(node["class_name"], []).append(node["id"])
            if node.get("category") == "Rooms":
                self.room_classes.add(node["class_name"])
        self._display = self._unique_display_names()
        self._phrases: dict[str, list[str]] = {}  # phrase -> class names, exact names first
        for cls, shown in self._display.items():
            for phrase in {shown, cls.replace("_", " ")}:
                self._phrases.setdefault(phrase, []).append(cls)
        for word, classes in ALIASES.items():
            if word not in self._phrases:
                present = [c for c in classes if c in self.instances]
                if present:
                    self._phrases[word] = present

    def _unique_display_names(self) -> dict[str, str]:
        shown = {cls: display_name(cls) for cls in self.instances}
        counts: dict[str, int] = {}
        for name in shown.values():
            counts[name] = counts.get(name, 0) + 1
        # two classes with one everyday form keep their plain class names instead
        return {cls: (name if counts[name] == 1 else cls.replace("_", " ")) for cls, name in shown.items()}

    def label(self, node_id: int) -> str:
        """How the observations name `node_id`: "kitchen table", or "chair 2" among several chairs."""
        cls = self.class_of[node_id]
        ids = self.instances[cls]
        return self._display[cls] if len(ids) == 1 else f"{self._display[cls]} {ids.index(node_id) + 1}"

    def candidates(self, phrase: str) -> list[int]:
        """Every id the phrase may mean ("chair" -> all chairs, "chair 2" -> one), in id order."""
        text = normalise_phrase(phrase)
        if text in self._phrases:
            return sorted(i for cls in self._phrases[text] for i in self.instances[cls])
        numbered = _NUMBERED.match(text)
        if numbered and numbered.group("name") in self._phrases:
            index = int(numbered.group("number")) - 1
            for cls in self._phrases[numbered.group("name")]:
                if 0 <= index < len(self.instances[cls]):
                    return [self.instances[cls][index]]
        return []

    def in_room(self, phrase: str, room_of: Callable[[int], int | None]) -> list[int]:
        """Candidates of a room-qualified name: "kitchen table", "bathroom sink", "bedroom light"."""
        text = normalise_phrase(phrase)
        for room_phrase in sorted(self._phrases, key=len, reverse=True):
            rooms = [
                i
                for cls in self._phrases[room_phrase]
                for i in self.instances[cls]
                if self.class_of[i] in self.room_classes
            ]
            if rooms and text.startswith(room_phrase + " "):
                rest = text[len(room_phrase) + 1 :]
                return [i for i in self.candidates(rest) if room_of(i) in rooms]
        return []

    def resolve(
        self, phrase: str, rank: Callable[[int], int], room_of: Callable[[int], int | None] | None = None
    ) -> int | None:
        """The id meant by `phrase`: among its candidates the one with the lowest `rank`
        (the env ranks held < next to the agent < visible < elsewhere), then the lowest id.
        A name no object has may start with a room ("kitchen table": a table of that room)."""
        found = self.candidates(phrase) or (self.in_room(phrase, room_of) if room_of else [])
        return min(found, key=lambda i: (rank(i), i)) if found else None
