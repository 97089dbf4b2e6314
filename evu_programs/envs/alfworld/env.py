"""`AlfworldEnv`: the `TextEnv` over the real ALFWorld text engine (textworld's PddlEnv)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from evu_programs.envs.alfworld._engine import make_engine
from evu_programs.envs.alfworld.expert import ExpertPath, ExpertSettings, search_path
from evu_programs.envs.alfworld.state import world_state_from_facts
from evu_programs.envs.base import EpisodeStart, StepResult, Task
from evu_programs.envs.state import WorldState
from evu_programs.envs.text import normalise
from evu_programs.errors import MissingDataError

__all__ = ["NOTHING_HAPPENS", "AlfworldEnv", "split_intro"]

#: What the engine answers to a command it cannot carry out.
NOTHING_HAPPENS = "Nothing happens."
_TASK_PREFIX = "Your task is to:"


def split_intro(text: str) -> tuple[str, str]:
    """(goal sentence, room description) from the engine's first message.

    The welcome banner (`-= ... =-`) is dropped; the goal is the `Your task is to: ...` line.
    """
    goal, kept = "", []
    for line in text.strip().splitlines():
        stripped = line.strip()
        if stripped.startswith(_TASK_PREFIX):
            goal = stripped
        elif stripped.startswith("-=") and stripped.endswith("=-"):
            continue
        elif stripped:
            kept.append(stripped)
    return goal, "\n".join(kept)


def _key(game: str) -> tuple[str, int]:
    return game, Path(game).stat().st_mtime_ns


class AlfworldEnv:
    """Plays ALFWorld games (`Task.data["game_file"]`) through the real engine.

    One engine instance is reused across episodes. `expert` picks the expert (see
    `evu_programs.envs.alfworld.expert`): ALFWorld's PDDL planner (fast-downward, the default) or
    the searching expert that knows only what it has seen, with injected refused mistakes;
    `expert_actions` plays it on a second, private engine so that it never disturbs the episode
    being played. Step limits are the program's job, not this class's.
    """

    def __init__(self, expert: ExpertSettings | None = None) -> None:
        self.expert = expert or ExpertSettings()
        self._engine: Any = None
        self._planner: Any = None
        self._state: Any = None
        self._plans: dict[tuple[str, int], list[str]] = {}  # (game file, mtime) -> planner's plan
        self._paths: dict[tuple[str, int, str], ExpertPath] = {}  # (game, mtime, task id) -> search path
        self._score = 0.0

    @staticmethod
    def _game_file(task: Task) -> str:
        game = task.data.get("game_file")
        if not game:
            raise MissingDataError(
                f"task {task.id} has no game_file; load tasks with evu.tasks('alfworld', ...)"
            )
        if not Path(game).is_file():
            raise MissingDataError(f"ALFWorld game file not found: {game}")
        return str(game)

    def reset(self, task: Task) -> EpisodeStart:
        """Load the task's game and return its goal and opening description."""
        game = self._game_file(task)
        if self._engine is None:
            self._engine = make_engine()
        self._engine.load(game)
        self._state = self._engine.reset()
        self._score = 0.0
        self._plans.setdefault(_key(game), list(self._state["extra.expert_plan"]))
        goal, observation = split_intro(self._state.feedback)
        return EpisodeStart(goal=goal or (task.goal or ""), observation=observation)

    def step(self, action: str) -> StepResult:
        """Send one command. An impossible one gets "Nothing happens." and `valid=False`.

        `score` is 1.0 once the task is won, else 0.0; `reward` is the change in score.
        """
        if self._state is None:
            raise RuntimeError("AlfworldEnv.step() called before reset()")
        # the engine matches commands exactly: forgive case and spacing only
        self._state, _, _ = self._engine.step(normalise(action))
        observation = str(self._state.feedback).strip()
        won = bool(self._state["won"])
        score = 1.0 if won else 0.0
        reward, self._score = score - self._score, score
        return StepResult(
            observation=observation,
            reward=reward,
            done=won,
            score=score,
            success=won,
            valid=observation != NOTHING_HAPPENS,
            info={"won": won, "expert_plan": list(self._state.get("extra.expert_plan") or [])},
        )

    def valid_actions(self) -> list[str]:
        """The engine's admissible commands in the current state (sorted, as the engine gives them)."""
        if self._state is None:
            return []
        return list(self._state["admissible_commands"])

    def world_state(self) -> WorldState:
        """The game's current facts as a `WorldState` (read-only)."""
        if self._state is None:
            raise RuntimeError("AlfworldEnv.world_state() called before reset()")
        return world_state_from_facts(self._state["facts"])

    def expert_actions(self, task: Task) -> list[str]:
        """The expert's path from the task's start state (cached per game file): the planner's
        solution, or the searching expert's path (`expert_path`); with a failure rate, injected
        mistakes the engine refuses are part of it."""
        if self.expert.kind == "search":
            return self.expert_path(task).actions
        game = self._game_file(task)
        key = _key(game)
        if key not in self._plans:
            self._plans[key] = list(self._private(game).reset()["extra.expert_plan"])
        plan = list(self._plans[key])
        if self.expert.rate > 0:  # the planner's path with mistakes: played like a search path
            return self.expert_path(task).actions
        return plan

    def expert_path(self, task: Task) -> ExpertPath:
        """The expert's path for `task` with each step's role (cached per game file and task): the
        searching expert's, or for `kind="planner"` the planner's steps with the same injected
        mistakes."""
        game = self._game_file(task)
        key = (*_key(game), task.id)
        if key not in self._paths:
            engine = self._private(game)
            omniscient = self.expert.kind == "planner"
            self._paths[key] = search_path(engine, game, task.id, self.expert, omniscient=omniscient)
        return self._paths[key]

    def _private(self, game: str) -> Any:
        """The private planner engine, with `game` loaded."""
        if self._planner is None:
            self._planner = make_engine()
        self._planner.load(game)
        return self._planner

    def close(self) -> None:
        """Release both engines."""
        for engine in (self._engine, self._planner):
            if engine is not None:
                engine.close()
        self._engine = self._planner = self._state = None
