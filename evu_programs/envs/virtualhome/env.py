"""`VirtualHomeEnv`: the evolving-graph simulator of `virtualhome-eval` behind `TextEnv`.

Each command is parsed with the action table (`actions.py`), its object names are resolved to
graph ids (`naming.py`: held, then next to the agent, then visible, then anywhere; lowest id on
ties), and the resulting script line runs through the simulator's `ScriptExecutor` one step at
a time on an `EnvironmentState` that selects objects by id. A command the simulator refuses (or
that names no known verb or object) changes nothing, answers "Nothing happens." with
`valid=False`, and the episode goes on. The score is the share of goal conditions met
(`goals.py`); the episode is done, and a success, when all are met.

`valid_actions()` lists, for the current state, the commands the simulator would accept:
walking to each room and visible object, and every one- and two-object command on visible or
held objects that passes the simulator's own checks (a dry run, nothing changes). It costs
tens of milliseconds, so the spec does not ask for it every step (`lists_valid_actions=False`);
walking to objects out of sight is also allowed and not listed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

from evu_programs.envs.base import EpisodeStart, StepResult, Task
from evu_programs.envs.state import WorldState
from evu_programs.envs.virtualhome import dataset
from evu_programs.envs.virtualhome.actions import (
    LOOK_AROUND,
    VERBS,
    parse_action,
    script_line,
    verb_for_script,
)
from evu_programs.envs.virtualhome.goals import Condition, GoalChecker, derive_conditions
from evu_programs.envs.virtualhome.graph import Snapshot
from evu_programs.envs.virtualhome.naming import Namer
from evu_programs.envs.virtualhome.observe import (
    NOTHING_HAPPENS,
    changes,
    listable,
    room_view,
    status,
    visible_ids,
)
from evu_programs.envs.virtualhome.sim import load_sim
from evu_programs.envs.virtualhome.state import world_state_from_graph
from evu_programs.errors import EvuError

__all__ = ["VirtualHomeEnv", "Scene", "scene"]


@dataclass
class Scene:
    """What one program's episodes share: graphs, names and goal conditions (read-only)."""

    program: dataset.Program
    graph: Any  # the simulator's EnvironmentGraph of the initial state
    init: Snapshot
    namer: Namer
    conditions: list[Condition]
    checker: GoalChecker


@lru_cache(maxsize=16)
def scene(locator: str) -> Scene:
    """Load (and cache) the scene of program `locator`."""
    sim = load_sim()
    prog = dataset.program(locator)
    init_dict, final_dict = dataset.load_graphs(prog.locator)
    init, final = Snapshot.from_dict(init_dict), Snapshot.from_dict(final_dict)
    namer = Namer(init_dict["nodes"])
    conditions = derive_conditions(init, final, prog.lines)
    checker = GoalChecker(conditions, init, namer.instances, namer.class_of)
    graph = sim.environment.EnvironmentGraph(init_dict)
    return Scene(prog, graph, init, namer, conditions, checker)


@dataclass
class _Episode:
    """The evolving state of one episode."""

    scene: Scene
    state: Any = None  # the simulator's EnvironmentState
    now: Snapshot | None = None
    visible: set[int] = field(default_factory=set)
    score: float = 0.0
    success: bool = False
    _visible_key: Any = None

    def __post_init__(self) -> None:
        sim = load_sim()
        self.state = sim.environment.EnvironmentState(self.scene.graph, {}, instance_selection=True)
        self.executor = sim.execution.ScriptExecutor(self.scene.graph, {})
        self._observe(self.scene.init)

    def _observe(self, now: Snapshot) -> None:
        self.now = now
        # what the visibility helper reads: containment, hands, open containers
        key = (
            frozenset((a, frozenset(bs)) for (a, rel), bs in now.out.items() if rel == "INSIDE"),
            frozenset(now.held()),
            frozenset(i for i, n in now.nodes.items() if "OPEN" in n["states"]),
        )
        if key != self._visible_key:
            self.visible, self._visible_key = visible_ids(now), key
        self.score, self.success = self.scene.checker.score(now)

    def rank(self, node_id: int) -> int:
        me = self.now.character
        if node_id in self.now.related(me, "HOLDS"):
            return 0
        if self.now.has(me, "CLOSE", node_id):
            return 1
        return 2 if node_id in self.visible else 3

    def within_reach(self, node_id: int) -> bool:
        """The simulator's own test of whether the agent can reach `node_id` where it stands."""
        sim = load_sim()
        node = self.state.get_node(node_id)
        return node is not None and bool(sim.execution._is_character_close_to(self.state, node, 0))

    def run(self, line: str, dry: bool = False) -> tuple[bool, str]:
        """Execute (or only check) one script line; (accepted, simulator message)."""
        sim = load_sim()
        self.executor.info = sim.execution.ExecutionInfo()
        try:
            script = sim.scripts.Script([sim.scripts.parse_script_line(line, 0)])
            if dry:
                return bool(
                    self.executor.check_one_step(script, self.state)
                ), self.executor.info.get_error_string()
            ok, new_state = self.executor.execute_one_step(script, self.state)
        except Exception as exc:  # the simulator raises on some impossible requests
            return False, f"{type(exc).__name__}: {exc}"
        if ok:
            self.state = new_state
            self._observe(Snapshot.overlay(self.scene.init, new_state))
        return ok, self.executor.info.get_error_string()


class VirtualHomeEnv:
    """One VirtualHome episode at a time on the shipped TrimmedTestScene1 programs."""

    def __init__(self) -> None:
        load_sim()  # fail early, with the install hint, when the extra is missing
        self._episode: _Episode | None = None

    # -- TextEnv ------------------------------------------------------------------------------
    def reset(self, task: Task) -> EpisodeStart:
        self._episode = _Episode(scene(_locator(task)))
        ep = self._episode
        observation = status(ep.now, ep.scene.namer) + "\n" + room_view(ep.now, ep.scene.namer, ep.visible)
        return EpisodeStart(goal=ep.scene.program.goal, observation=observation)

    def step(self, action: str) -> StepResult:
        ep = self._require()
        readings = parse_action(action)
        if not readings:
            return self._invalid(f"no command matches {action!r}")
        for reading in readings:
            ids = [ep.scene.namer.resolve(o, ep.rank, ep.now.room_of) for o in reading.objects]
            if all(i is not None for i in ids):
                break
        else:
            return self._invalid(f"no object called {', '.join(readings[0].objects)!r}")
        namer = ep.scene.namer
        if reading.verb.template == LOOK_AROUND:
            return self._result(status(ep.now, namer) + "\n" + room_view(ep.now, namer, ep.visible), 0.0, {})
        line = script_line(reading.script, [(namer.class_of[i], i) for i in ids])
        before, seen_before, score_before = ep.now, ep.visible, ep.score
        ok, message = ep.run(line)
        if not ok:
            return self._invalid(message or "the simulator refused the action", script=line)
        text = [reading.verb.feedback.format(*(namer.label(i) for i in ids))]
        text += changes(before, ep.now, namer, seen_before, ep.visible)
        text.append(status(ep.now, namer))
        if before.room_of(before.character) != ep.now.room_of(ep.now.character):
            text.append(room_view(ep.now, namer, ep.visible))
        return self._result("\n".join(text), ep.score - score_before, {"script": line})

    def world_state(self) -> WorldState:
        """What the agent could see and holds, from the scene graph (read-only)."""
        ep = self._require()
        return world_state_from_graph(ep.now, ep.scene.namer, ep.visible)

    def valid_actions(self) -> list[str]:
        ep = self._require()
        namer, now = ep.scene.namer, ep.now
        held = now.held()
        objects = sorted(i for i in ep.visible | set(held) if listable(now, i) or now.is_room(i))
        out = [f"walk to {namer.label(i)}" for i in objects if i not in held]
        for verb in VERBS:
            if verb.template in ("walk to OBJ", "run to OBJ") or not verb.script:
                continue
            if verb.arity == 0:
                combos = [()]
            elif verb.arity == 1:
                combos = [(i,) for i in objects if not now.is_room(i)]
            else:
                combos = [(h, i) for h in held for i in objects if i != h and not now.is_room(i)]
            for combo in combos:
                line = script_line(verb.script, [(namer.class_of[i], i) for i in combo])
                if ep.run(line, dry=True)[0]:
                    words = verb.template.split("OBJ")
                    out.append(
                        "".join(
                            w + (namer.label(combo[k]) if k < len(combo) else "") for k, w in enumerate(words)
                        ).strip()
                    )
        return out + [LOOK_AROUND]

    def expert_actions(self, task: Task) -> list[str]:
        """The task's gold program in our grammar (played on a scratch copy of the episode).

        `[FIND] X` becomes "walk to X", or nothing when X is already within reach (walking would
        move the agent away from what else it stands next to) or the agent sits or lies;
        `[PUTOBJBACK] X` becomes "put X on/in <where X was taken from>"; lines the grammar cannot
        say (none in the shipped programs) are left out."""
        sim = load_sim()
        ep = _Episode(scene(_locator(task)))
        namer = ep.scene.namer
        actions = []
        for index, raw in enumerate(ep.scene.program.lines):
            line = sim.scripts.parse_script_line(raw, index)
            name, ids = line.action.name, [p.instance for p in line.parameters]
            if name == "FIND":
                if ep.within_reach(ids[0]) or {"SITTING", "LYING"} & ep.now.states(ep.now.character):
                    continue
                name = "WALK"
            elif name == "PUTOBJBACK":
                place = ep.state.executor_data.get((sim.scripts.Action.GRAB, ids[0]))
                if place is None:
                    continue
                name = "PUTBACK" if place[1] == sim.environment.Relation.ON else "PUTIN"
                ids = [ids[0], place[0].id]
            try:
                _, wording = verb_for_script(name)
            except KeyError:
                continue
            parts = wording.split("OBJ")
            command = "".join(p + (namer.label(ids[k]) if k < len(ids) else "") for k, p in enumerate(parts))
            actions.append(command.strip())
            self._play_on(ep, command)
        return actions

    def close(self) -> None:
        self._episode = None

    # -- helpers ------------------------------------------------------------------------------
    def conditions(self) -> list[str]:
        """The current episode's goal conditions in words (for reports and debugging)."""
        ep = self._require()
        return [
            c.describe(lambda i: ep.scene.namer.label(i) if i != ep.now.character else "you")
            for c in ep.scene.conditions
        ]

    @staticmethod
    def _play_on(ep: _Episode, command: str) -> bool:
        for reading in parse_action(command):
            ids = [ep.scene.namer.resolve(o, ep.rank, ep.now.room_of) for o in reading.objects]
            if all(i is not None for i in ids):
                line = script_line(reading.script, [(ep.scene.namer.class_of[i], i) for i in ids])
                return ep.run(line)[0]
        return False

    def _require(self) -> _Episode:
        if self._episode is None:
            raise EvuError("call reset(task) before step()")
        return self._episode

    def _result(self, observation: str, reward: float, info: dict[str, Any]) -> StepResult:
        ep = self._require()
        met = round(ep.score * len(ep.scene.conditions))
        return StepResult(
            observation=observation,
            reward=reward,
            done=ep.success,
            score=ep.score,
            success=ep.success,
            valid=True,
            info={**info, "conditions_met": met, "conditions": len(ep.scene.conditions)},
        )

    def _invalid(self, reason: str, script: str | None = None) -> StepResult:
        ep = self._require()
        info = {"reason": reason, **({"script": script} if script else {})}
        return StepResult(
            observation=NOTHING_HAPPENS,
            reward=0.0,
            done=ep.success,
            score=ep.score,
            success=ep.success,
            valid=False,
            info=info,
        )

    def __enter__(self) -> VirtualHomeEnv:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _locator(task: Task) -> str:
    locator = task.data.get("program") or task.name
    if not locator:
        raise EvuError(f"task {task.id!r} names no VirtualHome program (data['program'])")
    return str(locator)
