"""Belief facts: one clause per fact, read from a `WorldState` and checked against one.

A belief text is clauses separated by `;` (or new lines), each `subject: item, item`:

    at: countertop 1; holding: plate 1; plate 1: hot; cabinet 2: open; cup 1: in countertop 1;
    done: plate is hot

`at` names where the agent is, `holding` what it carries (`nothing` for empty hands), `done`
the parts of the task the env reports finished; any other subject is an object, whose items are
where it is (`in X` / `on X`), `open` / `closed`, `on` / `off` (switched), or a property word
(`hot`, `clean`; `not hot` for its negation). `format_belief` writes this text from `Fact`s,
`parse_belief` reads it back (also from a model's free-written belief: clauses it cannot read
are returned apart), and `holds` says whether a fact is true in a state. Env-specific reading
of the true state, of the objects an observation names and of the facts it states lives in
`envs/<env>/facts.py`."""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from typing import NamedTuple, Protocol

from evu_programs.envs.base import Task, TextEnv
from evu_programs.envs.state import ObjectState, WorldState
from evu_programs.envs.text import normalise

__all__ = [
    "Fact",
    "EnvFacts",
    "AGENT",
    "TASK",
    "object_facts",
    "agent_facts",
    "format_belief",
    "parse_belief",
    "holds",
    "find_objects",
    "named_in",
    "listed",
]

AGENT = "you"
TASK = "task"
_AT_WORDS = {"at", "location", "you are at", "you are in", "in", "room"}
_HOLD_WORDS = {"holding", "held", "inventory", "carrying", "you hold", "you are holding"}
_DONE_WORDS = {"done", "progress", "completed", "achieved"}
_NOTHING = {"nothing", "none", "empty", "no object", "empty hands"}


class Fact(NamedTuple):
    """One checkable clause: `subject` (an object, `AGENT` or `TASK`), `key` and `value`.

    Keys: `at` (value: a place), `holding` (an object, or "nothing"), `in` / `on` (the holder),
    `open` ("open"/"closed"), `power` ("on"/"off"), `is` (a property word, "not <word>" when
    false), `done` (a progress phrase)."""

    subject: str
    key: str
    value: str

    @property
    def item(self) -> str:
        """How the fact reads inside its subject's clause."""
        if self.key in ("in", "on"):
            return f"{self.key} {self.value}"
        return self.value


def object_facts(obj: ObjectState, with_place: bool = True) -> list[Fact]:
    """The facts a `WorldState` object states: placement (unless held), open, switched, properties."""
    out = []
    if with_place and not obj.held:
        if obj.parent:
            out.append(Fact(obj.name, obj.relation if obj.relation in ("in", "on") else "in", obj.parent))
        elif obj.room:
            out.append(Fact(obj.name, "in", obj.room))
    if obj.open is not None:
        out.append(Fact(obj.name, "open", "open" if obj.open else "closed"))
    if obj.on is not None:
        out.append(Fact(obj.name, "power", "on" if obj.on else "off"))
    for prop, value in sorted(obj.properties.items()):
        out.append(Fact(obj.name, "is", prop if value else f"not {prop}"))
    return out


def agent_facts(state: WorldState) -> list[Fact]:
    """Where the agent is (when it is anywhere) and what it holds."""
    out = [Fact(AGENT, "at", state.location)] if state.location else []
    held = sorted(state.inventory)
    out += [Fact(AGENT, "holding", name) for name in held] or [Fact(AGENT, "holding", "nothing")]
    return out


def format_belief(facts: Iterable[Fact]) -> str:
    """The belief text of `facts`: `at`, `holding`, the objects in first-mention order, `done`."""
    facts = list(dict.fromkeys(facts))
    clauses: dict[str, list[str]] = {}
    for f in facts:
        subject = {AGENT: f.key, TASK: "done"}.get(f.subject, f.subject)
        clauses.setdefault(subject, []).append(f.item)
    order = ["at", "holding"] + [s for s in clauses if s not in ("at", "holding", "done")] + ["done"]
    return "; ".join(f"{s}: {', '.join(clauses[s])}" for s in order if s in clauses)


def _clauses(text: str) -> list[str]:
    return [c.strip(" .\t-*") for c in re.split(r"[;\n]+", text or "") if c.strip(" .\t-*")]


def _item(subject: str, item: str) -> Fact | None:
    word = normalise(item).strip(" .")
    if not word:
        return None
    if word in ("open", "opened"):
        return Fact(subject, "open", "open")
    if word in ("closed", "shut"):
        return Fact(subject, "open", "closed")
    if word in ("on", "switched on", "turned on", "off", "switched off", "turned off"):
        return Fact(subject, "power", word.split()[-1])
    if word in ("held", "in hand", "carried"):
        return Fact(AGENT, "holding", subject)
    match = re.fullmatch(r"(in|on|inside|at)\s+(?:the\s+)?(.+)", word)
    if match:
        return Fact(subject, "on" if match.group(1) == "on" else "in", match.group(2))
    match = re.fullmatch(r"(?:is\s+)?not\s+(\w+)", word)
    if match:
        return Fact(subject, "is", f"not {match.group(1)}")
    if re.fullmatch(r"(?:is\s+)?\w+", word):
        return Fact(subject, "is", word.split()[-1])
    return None


def parse_belief(text: str) -> tuple[list[Fact], list[str]]:
    """(facts, unread clauses or items) of a belief text in the format above. Case and extra
    spaces are forgiven, and so is a missing colon after `at` or `holding` (`at bed 1`, as a
    small model writes it); any other clause without `subject:`, or an item of another shape,
    is unread."""
    facts: list[Fact] = []
    unread: list[str] = []
    for clause in _clauses(text):
        bare = re.fullmatch(r"(at|holding)\s+(?!.*:)(.+)", normalise(clause))
        if bare:  # `at bed 1` reads as `at: bed 1`
            clause = f"{bare.group(1)}: {bare.group(2)}"
        subject, colon, rest = clause.partition(":")
        subject = normalise(subject)
        if not colon or not subject or not rest.strip():
            unread.append(clause)
            continue
        items = [i.strip() for i in rest.split(",") if i.strip()]
        if subject in _AT_WORDS:
            facts += [Fact(AGENT, "at", normalise(i)) for i in items[:1]]
            unread += items[1:]
        elif subject in _HOLD_WORDS:
            for i in items:
                name = normalise(i)
                facts.append(Fact(AGENT, "holding", "nothing" if name in _NOTHING else name))
        elif subject in _DONE_WORDS:
            facts += [Fact(TASK, "done", normalise(i)) for i in items]
        else:
            for i in items:
                fact = _item(subject, i)
                if fact is None:
                    unread.append(f"{subject}: {i}")
                else:
                    facts.append(fact)
    return facts, unread


def _norm(name: str | None) -> str:
    return normalise(name or "")


def find_objects(state: WorldState, name: str) -> list[ObjectState]:
    """The objects of `state` called `name` (case and spacing forgiven)."""
    key = _norm(name)
    return [o for o in state.objects if _norm(o.name) == key]


def _object_holds(fact: Fact, obj: ObjectState) -> bool:
    if fact.key in ("in", "on"):
        return not obj.held and _norm(fact.value) in {_norm(obj.parent), _norm(obj.room)}
    if fact.key == "open":
        return obj.open is not None and obj.open == (fact.value == "open")
    if fact.key == "power":
        return obj.on is not None and obj.on == (fact.value == "on")
    if fact.key == "is":
        negated = fact.value.startswith("not ")
        prop = fact.value[4:] if negated else fact.value
        return bool(obj.properties.get(prop, False)) != negated
    return False


def holds(fact: Fact, state: WorldState, progress: Sequence[str] = ()) -> bool:
    """Whether `fact` is true in `state`; a `done` fact is true when `progress` (the env's
    finished parts of the task, see `envs/<env>/facts.py`) lists it."""
    if fact.subject == AGENT and fact.key == "at":
        return _norm(state.location) == _norm(fact.value)
    if fact.subject == AGENT and fact.key == "holding":
        held = {_norm(n) for n in state.inventory}
        return not held if _norm(fact.value) == "nothing" else _norm(fact.value) in held
    if fact.subject == TASK:
        return _norm(fact.value) in {_norm(p) for p in progress}
    return any(_object_holds(fact, o) for o in find_objects(state, fact.subject))


def listed(text: str) -> list[str]:
    """The items of a listing as observations write it: 'a mug 1, an apple, and the key 2'
    -> ['mug 1', 'apple', 'key 2'] ('nothing' -> [])."""
    items = re.split(r",\s*(?:and\s+)?|\s+and\s+", (text or "").strip().rstrip("."))
    out = [re.sub(r"^(?:an?|the|some)\s+", "", i.strip(), flags=re.IGNORECASE) for i in items]
    return [i for i in out if i and i.lower() != "nothing"]


def named_in(text: str, names: Iterable[str]) -> set[str]:
    """The names that occur in `text` as whole words, longest first, each span read once (so
    'orange juice' does not also count as 'orange')."""
    low = f" {normalise(text or '')} "
    found: set[str] = set()
    for name in sorted(set(names), key=len, reverse=True):
        pattern = re.compile(rf"(?<![\w-]){re.escape(_norm(name))}(?![\w-])")
        if pattern.search(low):
            found.add(name)
            low = pattern.sub("#", low)
    return found


class EnvFacts(Protocol):
    """What the env-grounded annotator and the belief checker need from one env (each env's
    `envs/<env>/facts.py` has one; `evu_programs.export.grounded` keeps the registry)."""

    env: str
    #: True: a belief lists every object perceived; False: only those the goal or the agent's
    #: own actions so far name, what it holds and where those are (for envs whose rooms show
    #: dozens of objects at once; see `evu_programs.export.grounded.tracker`).
    lists_everything_seen: bool

    def truth(self, env: TextEnv) -> WorldState:
        """The full true state of a live env: every object, also those the agent cannot see."""
        ...

    def perceived(self, env: TextEnv, truth: WorldState, observation: str) -> set[str]:
        """Names of the objects of `truth` that `observation` names (what the agent has been
        told about now; an object in view that the text does not name is not perceived)."""
        ...

    def stated(self, env: TextEnv, truth: WorldState, observation: str) -> list[Fact]:
        """The object facts `observation` states in so many words: where a thing is (`in X` /
        `on X`), open/closed, on/off, a property word. Read from the text, not from `truth`
        (which only names the objects); the tracker keeps those that `truth` confirms. An
        attribute the text does not state (a freezer's power, a lamp's `off` before anyone
        switched it) is not a stated fact."""
        ...

    def expected(self, action: str, before: WorldState) -> list[Fact]:
        """What `action` should bring about, from its meaning and what the agent knew when it
        took it (`before`: its location and the objects it had perceived, used only to name
        places: where a dropped thing lands, which room an object walked to is in); [] for a
        look or a wait."""
        ...

    def progress(self, env: TextEnv, task: Task, state: WorldState) -> list[str]:
        """The parts of `task` finished, as `done` phrases: those `state` shows (it may hold only
        the objects the agent knows), or those the engine of `env` reports."""
        ...
