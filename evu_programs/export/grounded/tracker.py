"""What the agent could know at each step: what the observations so far said, while still true.

Beliefs come from the text alone. At each step the env's `EnvFacts` reads the observation:
`perceived` gives the objects it names and `stated` the facts it states about them (where a
thing is, open/closed, on/off, a property word such as `hot`). `BeliefTracker` remembers, per
object and attribute, the last value an observation stated, and forgets it once the true state
denies it (it changed out of sight: the old value is false and the new one unknown). The true
state never adds anything: an attribute no observation stated (a ScienceWorld freezer's power,
an ALFWorld lamp's `off` before it was switched) is not believed, and a stated fact the true
state does not confirm is not kept either, so every belief is true and was said.

The belief at a step is:

- `at`: where the agent is, once an observation has named that place;
- `holding`: what it carries that an observation named while it carried it (`nothing` for empty
  hands; no clause when it carries only things never named, such as ScienceWorld's starting
  inventory);
- each remembered object's facts, in first-named order;
- `done`: the env's finished parts of the task whose objects were all named (where the env reads
  progress from a state, it reads the remembered objects, not the true ones).

Which objects are listed. Where an observation shows a handful of things (ALFWorld, the light
env: `EnvFacts.lists_everything_seen`) every remembered object is. Where a room shows dozens
(ScienceWorld, VirtualHome) a belief lists only the objects the goal names (by name or by kind:
"mug" for "mug 2"), those named in the agent's own actions so far, what it holds, and the holders
those were last seen in or on. All of that is known at step t, so the belief at t never depends
on the actions after t: annotating a path cut after step t gives the same beliefs up to t.
Objects that share a name with another object are left out (a fact about "water" would not say
which). `walk` plays actions on an env and returns each step's `Moment`."""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from evu_programs.envs.base import StepResult, Task, TextEnv
from evu_programs.envs.facts import AGENT, TASK, EnvFacts, Fact, holds, named_in, object_facts
from evu_programs.envs.state import ObjectState, WorldState

__all__ = ["BeliefTracker", "Moment", "walk", "names_seen"]

_ORDER = {"place": 0, "open": 1, "power": 2, "is": 3}


def _slot(fact: Fact) -> tuple[str, str]:
    """Which remembered attribute a fact sets: its place, open, power, or one property word."""
    if fact.key in ("in", "on"):
        return ("place", "")
    if fact.key == "is":
        return ("is", fact.value.removeprefix("not "))
    return (fact.key, "")


def _kind(name: str) -> str:
    """'mug 2' -> 'mug'."""
    return re.sub(r"\s+\d+$", "", name.lower())


class BeliefTracker:
    """What the observations of one episode of `task` said, fact by fact (`goal`: the goal text,
    which decides the listed objects where `facts.lists_everything_seen` is False; the task's
    own goal when not given)."""

    def __init__(self, facts: EnvFacts, task: Task, goal: str | None = None):
        self.facts, self.task = facts, task
        self.goal = (task.goal or "") if goal is None else goal
        self._memory: dict[str, dict[tuple[str, str], Fact]] = {}  # name -> slot -> fact
        self._rooms: dict[str, str] = {}  # name -> the room it was last named in
        self._seen: set[str] = set()  # object names named so far (lower case)
        self._places: set[str] = set()  # place names named so far (lower case)
        self._held: set[str] = set()  # carried objects named while carried (lower case)
        self._acted: set[str] = set()  # objects the agent's actions so far named (lower case)
        self._goal_words: set[str] | None = None  # names and kinds the goal names (lower case)

    @property
    def seen(self) -> frozenset[str]:
        """Names of every object an observation has named so far (lower case)."""
        return frozenset(self._seen)

    def act(self, action: str, truth: WorldState) -> None:
        """Note the objects the agent's `action` names (`truth`: the state it is taken in)."""
        self._acted |= {n.lower() for n in named_in(action, {o.name for o in truth.objects})}

    def see(self, env: TextEnv, truth: WorldState, observation: str) -> None:
        """Remember what `observation` names and states, as far as `truth` confirms it."""
        counts: dict[str, int] = {}
        for o in truth.objects:
            counts[o.name] = counts.get(o.name, 0) + 1
        names = self.facts.perceived(env, truth, observation)
        self._seen |= {n.lower() for n in names}
        where = [*truth.places, *([truth.location] if truth.location else [])]
        self._places |= {p.lower() for p in named_in(observation, where)}
        for o in truth.objects:
            if o.name in names and counts[o.name] == 1:
                self._memory.setdefault(o.name, {})
                if o.held:
                    self._held.add(o.name.lower())
                elif o.room:
                    self._rooms[o.name] = o.room
        for fact in _stated(self.facts, env, truth, observation, names):
            if fact.subject in names and counts.get(fact.subject) == 1 and holds(fact, truth):
                self._memory[fact.subject][_slot(fact)] = fact
        self._forget(truth)
        if self._goal_words is None:
            words = {o.name for o in truth.objects} | {_kind(o.name) for o in truth.objects}
            self._goal_words = {w.lower() for w in named_in(self.goal, words)}

    def _forget(self, truth: WorldState) -> None:
        """Drop remembered facts the true state denies, and hands that no longer hold a thing."""
        for slots in self._memory.values():
            for slot in [s for s, f in slots.items() if not holds(f, truth)]:
                del slots[slot]
        self._held &= {n.lower() for n in truth.inventory}

    def _object(self, name: str, truth: WorldState) -> ObjectState:
        """`name` as remembered: only its stated attributes, placed where last stated."""
        slots = self._memory[name]
        room = self._rooms.get(name)
        place = slots.get(("place", ""))
        parent = place.value if place and place.value != room else None
        power, opened = slots.get(("power", "")), slots.get(("open", ""))
        return ObjectState(
            name=name,
            room=room,
            parent=parent,
            relation=place.key if place else "in",
            held=name.lower() in self._held,
            portable=any(o.portable for o in truth.objects if o.name == name),
            open=None if opened is None else opened.value == "open",
            on=None if power is None else power.value == "on",
            properties={s[1]: not f.value.startswith("not ") for s, f in slots.items() if s[0] == "is"},
        )

    def known(self, truth: WorldState) -> WorldState:
        """The agent's knowledge as a state: every object named so far, each with only the
        attributes observations stated (still true in `truth`); the place it is at once named."""
        here = truth.location if truth.location and truth.location.lower() in self._places else None
        objects = [self._object(name, truth) for name in self._memory]
        return truth.model_copy(update={"location": here, "objects": objects})

    def _listed(self, truth: WorldState) -> list[str]:
        """The remembered objects a belief lists (see the module docstring)."""
        if self.facts.lists_everything_seen:
            return list(self._memory)
        goal = self._goal_words or set()
        picked = {
            n
            for n in self._memory
            if n.lower() in self._acted or n.lower() in self._held or {n.lower(), _kind(n)} & goal
        }
        holders = {f.value for n in picked for s, f in self._memory[n].items() if s[0] == "place"}
        return [n for n in self._memory if n in picked or n in holders]

    def belief(self, env: TextEnv, truth: WorldState, progress: Sequence[str]) -> list[Fact]:
        """The facts the agent can know now, all true in `truth` (`progress`: the env's own
        finished phrases in `truth`)."""
        known = self.known(truth)
        out = [Fact(AGENT, "at", known.location)] if known.location else []
        held = sorted(n for n in truth.inventory if n.lower() in self._held)
        if held:
            out += [Fact(AGENT, "holding", n) for n in held]
        elif not truth.inventory:
            out.append(Fact(AGENT, "holding", "nothing"))
        for name in self._listed(truth):
            slots = self._memory[name]
            out += [slots[s] for s in sorted(slots, key=lambda s: (_ORDER[s[0]], s[1]))]
        done = set(progress)
        names = {o.name for o in truth.objects}
        out += [
            Fact(TASK, "done", p)
            for p in self.facts.progress(env, self.task, known)
            if p in done and names_seen(p, names, self.seen)
        ]
        return out


def _stated(
    facts: EnvFacts, env: TextEnv, truth: WorldState, observation: str, names: set[str]
) -> list[Fact]:
    """`facts.stated`, or, for an env's facts written before it existed, every fact of the
    objects the observation names."""
    read = getattr(facts, "stated", None)
    if callable(read):
        return list(read(env, truth, observation))
    return [f for o in truth.objects if o.name in names for f in object_facts(o)]


def names_seen(phrase: str, names: Iterable[str], seen: Iterable[str]) -> bool:
    """Whether every object of `names` that `phrase` mentions was perceived (`seen`, lower case)."""
    known = set(seen)
    return all(n.lower() in known for n in named_in(phrase, names))


@dataclass(frozen=True)
class Moment:
    """The state an agent decides step `t` in: after the actions before t, with o_t shown."""

    t: int
    observation: str
    truth: WorldState
    progress: tuple[str, ...]
    belief: tuple[Fact, ...]
    known: WorldState  # what observations said, still true (what expectations may use)
    seen: frozenset[str]
    result: StepResult | None  # what a_{t-1} gave (None at t = 0)
    goal: str = ""  # the episode's goal text


def walk(facts: EnvFacts, env: TextEnv, task: Task, actions: Sequence[str]) -> list[Moment]:
    """Reset `env` to `task` and play `actions`, stopping once the task is done; one `Moment`
    before each action and one after the last. Each moment's belief reads only the goal, the
    observations so far and the actions before it."""
    start = env.reset(task)
    tracker = BeliefTracker(facts, task, start.goal)
    moments: list[Moment] = []

    def moment(t: int, observation: str, result: StepResult | None) -> Moment:
        truth = facts.truth(env)
        tracker.see(env, truth, observation)
        progress = tuple(facts.progress(env, task, truth))
        belief = tuple(tracker.belief(env, truth, progress))
        known = tracker.known(truth)
        return Moment(t, observation, truth, progress, belief, known, tracker.seen, result, start.goal)

    moments.append(moment(0, start.observation, None))
    for t, action in enumerate(actions):
        tracker.act(action, moments[-1].truth)
        result = env.step(action)
        moments.append(moment(t + 1, result.observation, result))
        if result.done:
            break
    return moments
