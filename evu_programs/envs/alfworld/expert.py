"""ALFWorld's experts: the omniscient planner, and a searching expert that knows only what it saw.

The planner (`kind="planner"`) is ALFWorld's PDDL solver run from the start state: it knows where
every object is, so its first `go to` is always the receptacle holding the target and none of its
actions fails. The searching expert (`kind="search"`) acts under partial knowledge:

- it knows the receptacles the opening description lists, and nothing of what they hold;
- it visits them in the order of a `LocationPrior` (how often a receptacle of each kind holds an
  object of the target's kind at the start of the *train* games, the game being played left out),
  opens the closed ones, and remembers every object it has seen and where;
- once it has seen what it needs (the target; for a look task also a lamp; for a two-object task
  the second one after delivering the first) it takes, transforms and places it, going back to
  remembered places where it must;
- with `failure_rate` r, each step is, with probability about r, an injected mistake the engine
  refuses ("Nothing happens."): a `take` of a remembered object from a receptacle where it is not,
  an `open` of a receptacle that is already open, or a `go to` the receptacle it stands at. The
  next step recovers (the expert's knowledge is unchanged, the engine's state too). The draws come
  from `random.Random` seeded with sha256(`seed`, task id): the same seed gives the same path in
  any process.

Every command the searching expert plans is checked against the engine's admissible commands; if
one is not admissible (or no receptacle is left to search), the rest of the path is the planner's
plan from that state (`ExpertPath.fallback` says so). The expert plays on an engine of its own
(`AlfworldEnv`'s private planner engine), whose every call holds the process-wide engine lock.

`path_stats` measures a played path from its actions and their validity alone (ALFWorld's
grammar): search steps (a `go to` or `open` of a receptacle the agent leaves without using it),
refused steps, and how many receptacles it reached before its first `take`.
"""

from __future__ import annotations

import hashlib
import json
import random
import re
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from evu_programs.envs.alfworld.layout import GAME_FILE, JSON_DIR, SPLIT_DIRS, TRAJ_FILE, data_root
from evu_programs.envs.alfworld.state import world_state_from_facts
from evu_programs.envs.state import ObjectState, WorldState
from evu_programs.envs.text import normalise
from evu_programs.errors import EvuError
from evu_programs.fileio import write_atomic

__all__ = [
    "DEFAULT_FAILURE_RATE",
    "ENV_OPTIONS",
    "EXPERT_KINDS",
    "ExpertPath",
    "ExpertSettings",
    "ExpertStep",
    "LocationPrior",
    "PathStats",
    "expert_settings",
    "game_counts",
    "path_stats",
    "search_path",
    "train_prior",
]

ExpertKind = Literal["search", "planner"]
#: The expert kinds and what each does.
EXPERT_KINDS: dict[str, str] = {
    "search": "searches receptacles in the order of a prior from the train games, remembers what it "
    "saw, then solves; injects refused mistakes at `failure_rate`",
    "planner": "ALFWorld's PDDL planner from the start state (knows every object's place)",
}
#: The searching expert's failure rate when none is given (the planner's is 0).
DEFAULT_FAILURE_RATE = 0.15
MAX_FAILURE_RATE = 0.5
#: ALFWorld's env options (`--env-option KEY=VALUE`) -> `ExpertSettings` fields.
ENV_OPTIONS: dict[str, str] = {"expert": "kind", "expert_failure_rate": "failure_rate", "expert_seed": "seed"}


class ExpertSettings(BaseModel):
    """Which expert `AlfworldEnv.expert_actions` plays, at which failure rate, under which seed."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    kind: ExpertKind = Field(default="planner", description="'search' or 'planner'")
    failure_rate: float | None = Field(
        default=None,
        ge=0.0,
        le=MAX_FAILURE_RATE,
        description=f"share of injected refused steps ({DEFAULT_FAILURE_RATE} for search, 0 for planner)",
    )
    seed: int = Field(default=0, description="seeds the failures, with the task id")

    @property
    def rate(self) -> float:
        """The failure rate in effect."""
        if self.failure_rate is not None:
            return self.failure_rate
        return DEFAULT_FAILURE_RATE if self.kind == "search" else 0.0

    def env_options(self) -> dict[str, Any]:
        """These settings as the env options that give them, defaults filled in."""
        return {"expert": self.kind, "expert_failure_rate": self.rate, "expert_seed": self.seed}


def expert_settings(options: Mapping[str, Any]) -> ExpertSettings:
    """Read ALFWorld's env options (`expert`, `expert_failure_rate`, `expert_seed`); a bad or
    unknown one is an `EvuError` with one line."""
    unknown = sorted(set(options) - set(ENV_OPTIONS))
    if unknown:
        valid = ", ".join(ENV_OPTIONS)
        raise EvuError(f"unknown alfworld env option(s): {', '.join(unknown)}; valid: {valid}")
    try:
        return ExpertSettings(**{ENV_OPTIONS[k]: v for k, v in options.items()})
    except ValidationError as exc:
        first = exc.errors()[0]
        name = next((k for k, v in ENV_OPTIONS.items() if v == (first["loc"] or ("",))[0]), "alfworld option")
        raise EvuError(f"alfworld env option {name}={first.get('input')!r}: {first['msg']}") from None


# ---------------------------------------------------------------- the prior over locations

_TYPE_RE = re.compile(r"\((objectType|receptacleType)\s+([^\s()]+)\s+([^\s()]+?)Type\)")
_IN_RE = re.compile(r"\(inReceptacle\s+([^\s()?]+)\s+([^\s()?]+)\)")


def game_counts(game_file: str | Path) -> tuple[Counter[tuple[str, str]], Counter[str]]:
    """(objects of kind o starting in a receptacle of kind r, receptacles of each kind) of one game,
    read from its PDDL problem's initial facts; kinds are lower case (`countertop`, `apple`)."""
    try:
        problem = str(json.loads(Path(game_file).read_text()).get("pddl_problem") or "")
    except (OSError, ValueError, AttributeError) as exc:
        raise EvuError(f"cannot read ALFWorld game {game_file}: {exc}") from None
    objects: dict[str, str] = {}
    receptacles: dict[str, str] = {}
    for which, name, kind in _TYPE_RE.findall(problem):
        (objects if which == "objectType" else receptacles)[name] = kind.lower()
    pairs = Counter(
        (objects[o], receptacles[r]) for o, r in _IN_RE.findall(problem) if o in objects and r in receptacles
    )
    return pairs, Counter(receptacles.values())


@dataclass(frozen=True)
class LocationPrior:
    """How often one receptacle of kind r holds an object of kind o at the start of a game:
    (objects of kind o found in receptacles of kind r) / (receptacles of kind r), over `games`."""

    pairs: Mapping[tuple[str, str], int] = field(default_factory=dict)
    receptacles: Mapping[str, int] = field(default_factory=dict)
    games: int = 0
    source: str = ""

    def rate(self, obj_kind: str, recep_kind: str) -> float:
        """Objects of `obj_kind` per receptacle of `recep_kind`; an object kind the games never
        show falls back to objects of any kind."""
        n = self.receptacles.get(recep_kind, 0)
        if n <= 0:
            return 0.0
        if any(c > 0 for (o, _), c in self.pairs.items() if o == obj_kind):
            return self.pairs.get((obj_kind, recep_kind), 0) / n
        return sum(c for (_, r), c in self.pairs.items() if r == recep_kind) / n

    def order(self, obj_kind: str, receptacles: Sequence[str]) -> list[str]:
        """`receptacles` (names such as `cabinet 2`) most likely first; ties by kind, then number."""
        return sorted(receptacles, key=lambda r: (-self.rate(obj_kind, _kind(r)), *_name_key(r)))

    def without(self, game_file: str | Path) -> LocationPrior:
        """This prior with one game's counts taken out (the game being played)."""
        pairs, receps = game_counts(game_file)
        left = {k: v - pairs.get(k, 0) for k, v in self.pairs.items()}
        kinds = {k: v - receps.get(k, 0) for k, v in self.receptacles.items()}
        return LocationPrior(
            pairs={k: v for k, v in left.items() if v > 0},
            receptacles={k: v for k, v in kinds.items() if v > 0},
            games=max(self.games - 1, 0),
            source=f"{self.source} (less {Path(game_file).parent.name})",
        )

    def to_json(self) -> dict[str, Any]:
        """A JSON-able form (`from_json` reads it back)."""
        return {
            "games": self.games,
            "source": self.source,
            "receptacles": dict(sorted(self.receptacles.items())),
            "pairs": [[o, r, c] for (o, r), c in sorted(self.pairs.items())],
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> LocationPrior:
        """The prior `to_json` wrote."""
        return cls(
            pairs={(str(o), str(r)): int(c) for o, r, c in data["pairs"]},
            receptacles={str(k): int(v) for k, v in data["receptacles"].items()},
            games=int(data["games"]),
            source=str(data["source"]),
        )


def _train_folder(root: Path | None) -> Path:
    return (root or data_root()) / JSON_DIR / SPLIT_DIRS["train"]


_PRIORS: dict[str, LocationPrior] = {}


def _prior_cache_dir() -> Path:
    from evu_programs.settings import CATALOGUE_DIR

    return Path(CATALOGUE_DIR.get()) / "alfworld"


def train_prior(root: Path | None = None) -> LocationPrior:
    """The `LocationPrior` of every train game under `root` (default `$ALFWORLD_DATA`):
    `json_2.1.1/train/*/*/game.tw-pddl`, each game's initial `inReceptacle` facts.

    Computed once per set of files (their paths, sizes and times) and kept in memory and in
    `EVU_CATALOGUE_DIR/alfworld/` (default `~/.cache/evu_programs/alfworld/`). Without train games
    it is empty, and the search order is the receptacles' names."""
    folder = _train_folder(root)
    games = sorted(folder.glob(f"*/*/{GAME_FILE}")) if folder.is_dir() else []
    digest = hashlib.sha256(str(folder.resolve()).encode())
    for game in games:
        stat = game.stat()
        digest.update(f"\x00{game.relative_to(folder)}\x00{stat.st_size}\x00{stat.st_mtime_ns}".encode())
    key = digest.hexdigest()[:20]
    if key in _PRIORS:
        return _PRIORS[key]
    cached = _prior_cache_dir() / f"prior-{key}.json"
    prior: LocationPrior | None = None
    if cached.is_file():
        try:
            prior = LocationPrior.from_json(json.loads(cached.read_text()))
        except (OSError, ValueError, KeyError, TypeError):
            prior = None
    if prior is None:
        pairs: Counter[tuple[str, str]] = Counter()
        receps: Counter[str] = Counter()
        for game in games:
            p, r = game_counts(game)
            pairs.update(p)
            receps.update(r)
        prior = LocationPrior(dict(pairs), dict(receps), len(games), f"{len(games)} train games in {folder}")
        try:
            cached.parent.mkdir(parents=True, exist_ok=True)
            write_atomic(cached, json.dumps(prior.to_json()) + "\n")
        except OSError:
            pass  # a cache we cannot write is only slower
    _PRIORS[key] = prior
    return prior


def prior_for(game_file: str | Path, root: Path | None = None) -> LocationPrior:
    """The train prior for playing `game_file`: with that game left out when it is a train game."""
    prior = train_prior(root)
    folder = _train_folder(root).resolve()
    game = Path(game_file).resolve()
    return prior.without(game) if folder in game.parents and prior.games else prior


# ---------------------------------------------------------------- the searching expert

Role = Literal["search", "solve", "failure", "planner"]


class ExpertStep(BaseModel):
    """One command of an expert path and why the expert played it."""

    action: str
    role: Role = Field(description="search, solve, failure (an injected refused mistake) or planner")
    observation: str = Field(default="", description="what the engine answered")


class ExpertPath(BaseModel):
    """A searching expert's path, as it played it on its own engine."""

    steps: list[ExpertStep] = Field(default_factory=list)
    won: bool = False
    fallback: bool = Field(default=False, description="the planner finished the path")
    order: list[str] = Field(default_factory=list, description="the prior's search order for the target")

    @property
    def actions(self) -> list[str]:
        """The commands, in order."""
        return [s.action for s in self.steps]


_VERBS = {
    "pick_clean_then_place_in_recep": ("clean", "sinkbasin"),
    "pick_heat_then_place_in_recep": ("heat", "microwave"),
    "pick_cool_then_place_in_recep": ("cool", "fridge"),
}


@dataclass(frozen=True)
class _Goal:
    task_type: str
    obj: str
    parent: str
    lamp: str

    @property
    def count(self) -> int:
        return 2 if self.task_type == "pick_two_obj_and_place" else 1


def _goal(game_file: str | Path) -> _Goal:
    path = Path(game_file).parent / TRAJ_FILE
    try:
        traj = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise EvuError(f"cannot read {path}: {exc}") from None
    params = traj.get("pddl_params") or {}
    return _Goal(
        task_type=str(traj.get("task_type", "")),
        obj=str(params.get("object_target") or "").lower(),
        parent=str(params.get("parent_target") or "").lower(),
        lamp=str(params.get("toggle_target") or "").lower()
        if traj.get("task_type") == "look_at_obj_in_light"
        else "",
    )


def _kind(name: str | None) -> str:
    """'cabinet 2' -> 'cabinet'."""
    return re.sub(r"\s+\d+$", "", name or "")


def _name_key(name: str) -> tuple[str, int]:
    match = re.fullmatch(r"(.*?)\s+(\d+)", name)
    return (match[1], int(match[2])) if match else (name, 0)


def _rng(seed: int, task_id: str) -> random.Random:
    digest = hashlib.sha256(f"evu-alfworld-expert|{seed}|{task_id}".encode()).digest()
    return random.Random(int.from_bytes(digest[:8], "big"))


class _Searcher:
    """Plays the searching expert on an engine, step by step, keeping only what it has seen."""

    def __init__(self, engine: Any, goal: _Goal, prior: LocationPrior, rng: random.Random, rate: float,
                 omniscient: bool):  # fmt: skip
        self.engine, self.goal, self.prior, self.rng, self.omniscient = engine, goal, prior, rng, omniscient
        self.q = rate / (1.0 - rate) if rate < 1 else 1.0  # one failure before a step with chance q
        self.state = engine.reset()
        truth = self._truth()
        self.places = list(truth.places)  # the opening description lists every receptacle
        self.known: dict[str, str] = {}  # object -> receptacle where last seen
        self.visited: set[str] = set()
        self.closed: dict[str, bool] = {}  # receptacle -> closed, as last seen
        self.transformed: set[str] = set()
        self.delivered: set[str] = set()
        self.target_parent: str | None = None
        self._orders: dict[str, list[str]] = {}
        self.path = ExpertPath(order=self._order(goal.obj))
        self._see(truth)

    def _order(self, kind: str) -> list[str]:
        if kind not in self._orders:
            self._orders[kind] = self.prior.order(kind, self.places)
        return self._orders[kind]

    def _truth(self) -> WorldState:
        return world_state_from_facts(self.state["facts"])

    def _see(self, truth: WorldState) -> None:
        """What the engine shows now: the receptacle the agent is at and, when it is open or has
        no door, what it holds (as `AlfworldFacts.perceived`); held objects leave `known`."""
        for name in truth.inventory:
            self.known.pop(name, None)
        here = truth.location
        if here is None:
            return
        holder = next((o for o in truth.objects if o.name == here), None)
        self.closed[here] = holder is not None and holder.open is False
        if self.closed[here]:
            return
        self.visited.add(here)
        inside = {o.name for o in truth.objects if o.parent == here and not o.held}
        for name in [n for n, r in self.known.items() if r == here and n not in inside]:
            del self.known[name]
        for name in sorted(inside):
            self.known[name] = here

    def _play(self, action: str, role: Role) -> None:
        self.state, _, _ = self.engine.step(action)
        feedback = str(self.state.feedback).strip()
        self.path.steps.append(ExpertStep(action=action, role=role, observation=feedback))
        self._see(self._truth())

    def run(self, limit: int) -> ExpertPath:
        while not self.state["won"]:
            if len(self.path.steps) >= limit:
                self._finish_with_planner()
                break
            truth = self._truth()
            decided = self._planned() if self.omniscient else self._next(truth)
            if decided is None or decided[0] not in self.state["admissible_commands"]:
                self._finish_with_planner()
                break
            if self.path.steps and self.rng.random() < self.q:
                mistake = self._mistake(truth)
                if mistake is not None:
                    self._play(mistake, "failure")
            action, role = decided
            self._play(action, role)
            self._note(action)
        self.path.won = bool(self.state["won"])
        return self.path

    def _planned(self) -> tuple[str, Role] | None:
        """The planner's next step from here (the omniscient expert)."""
        plan = list(self.state["extra.expert_plan"] or [])
        return (plan[0], "solve") if plan else None

    def _note(self, action: str) -> None:
        verb, _, rest = action.partition(" ")
        obj = rest.split(" with ")[0].split(" to ")[0]
        if verb in ("clean", "heat", "cool"):
            self.transformed.add(obj)
        elif verb == "move":
            self.delivered.add(obj)

    def _finish_with_planner(self) -> None:
        self.path.fallback = True
        for action in list(self.state["extra.expert_plan"] or []):
            if self.state["won"]:
                break
            self._play(action, "planner")

    def _go_or(self, here: str | None, place: str, then: str, role: Role = "solve") -> tuple[str, Role]:
        return (f"go to {place}", role) if here != place else (then, role)

    def _next(self, truth: WorldState) -> tuple[str, Role] | None:
        here, goal = truth.location, self.goal
        held = truth.inventory
        if held:
            x = held[0]
            if _kind(x) != goal.obj:
                return None
            if goal.task_type in _VERBS and x not in self.transformed:
                verb, appliance_kind = _VERBS[goal.task_type]
                appliance = self._first_of(appliance_kind)
                if appliance is None:
                    return None
                return self._go_or(here, appliance, f"{verb} {x} with {appliance}")
            if goal.lamp:
                lamp = next((n for n in sorted(self.known) if _kind(n) == goal.lamp), None)
                if lamp is None:
                    return self._search(here, goal.lamp)
                return self._go_or(here, self.known[lamp], f"use {lamp}")
            parent = self._parent(here)
            if parent is None:
                return None
            if here == parent and self.closed.get(parent):
                return f"open {parent}", "solve"
            return self._go_or(here, parent, f"move {x} to {parent}")
        wanted = [n for n in self.known if _kind(n) == goal.obj and n not in self.delivered]
        if wanted:
            x = next((n for n in wanted if self.known[n] == here), None) or min(wanted, key=_name_key)
            return self._go_or(here, self.known[x], f"take {x} from {self.known[x]}")
        return self._search(here, goal.obj)

    def _search(self, here: str | None, kind: str) -> tuple[str, Role] | None:
        if here is not None and here not in self.visited and self.closed.get(here):
            return f"open {here}", "search"
        left = [r for r in self._order(kind) if r not in self.visited]
        return (f"go to {left[0]}", "search") if left else None

    def _first_of(self, kind: str) -> str | None:
        found = sorted((p for p in self.places if _kind(p) == kind), key=_name_key)
        return found[0] if found else None

    def _parent(self, here: str | None) -> str | None:
        if self.target_parent is None:
            mine = sorted((p for p in self.places if _kind(p) == self.goal.parent), key=_name_key)
            if not mine:
                return None
            self.target_parent = here if here in mine else mine[0]
        return self.target_parent

    def _mistake(self, truth: WorldState) -> str | None:
        """A command the engine will refuse, of a kind a partly informed agent makes, or None."""
        here = truth.location
        if here is None:
            return None
        admissible = set(self.state["admissible_commands"])
        holder: ObjectState | None = next((o for o in truth.objects if o.name == here), None)
        kinds: list[list[str]] = [[f"go to {here}"]]
        if holder is not None and holder.open is True:
            kinds.append([f"open {here}"])
        stale = [f"take {n} from {here}" for n, r in sorted(self.known.items()) if r != here]
        if stale:
            kinds.append(stale)
        choices = [[c for c in k if c not in admissible] for k in kinds]
        choices = [c for c in choices if c]
        if not choices:
            return None
        return self.rng.choice(self.rng.choice(choices))


def search_path(
    engine: Any,
    game_file: str | Path,
    task_id: str,
    settings: ExpertSettings,
    prior: LocationPrior | None = None,
    *,
    omniscient: bool = False,
) -> ExpertPath:
    """The searching expert's path for `game_file` (already loaded into `engine`, which this
    resets and plays): `prior` defaults to `prior_for(game_file)`; failures per `settings`.
    `omniscient`: every step is the planner's next one instead (the planner's path, with the
    same injected mistakes)."""
    goal = _goal(game_file)
    chosen = prior if prior is not None else (LocationPrior() if omniscient else prior_for(game_file))
    searcher = _Searcher(engine, goal, chosen, _rng(settings.seed, task_id), settings.rate, omniscient)
    return searcher.run(limit=6 * len(searcher.places) + 40)


# ---------------------------------------------------------------- measuring a played path


class PathStats(BaseModel):
    """What one played ALFWorld path shows (from its actions and whether the env took them)."""

    steps: int = 0
    search_steps: int = Field(default=0, description="go to / open of a receptacle left without using it")
    refused_steps: int = Field(default=0, description="actions the env refused ('Nothing happens.')")
    receptacles_before_first_take: int | None = Field(
        default=None, description="distinct receptacles reached before the first successful take"
    )


_USE = re.compile(r"(take|move|put|heat|cool|clean|slice|use|toggle) ")


def path_stats(actions: Sequence[str], valid: Sequence[bool]) -> PathStats:
    """Measure a played path: a step is a search step when it is a successful `go to R` or
    `open R` and the agent leaves R (or the path ends) without another successful action there."""
    out = PathStats(steps=len(actions))
    reached: list[str] = []
    took = False
    visit: list[int] = []  # indices of the current visit's go to / open
    used = False
    for i, (action, ok) in enumerate(zip(actions, valid, strict=True)):
        text = normalise(action)
        if not ok:
            out.refused_steps += 1
            continue
        if text.startswith("go to "):
            if not used:
                out.search_steps += len(visit)
            visit, used = [i], False
            if not took and text[6:] not in reached:
                reached.append(text[6:])
        elif text.startswith("open "):
            visit.append(i)
        elif _USE.match(text):
            used = True
            if text.startswith("take ") and not took:
                took = True
                out.receptacles_before_first_take = len(reached)
    if not used:
        out.search_steps += len(visit)
    return out
