"""The real ScienceWorld engine behind `TextEnv`.

Steps go straight to the Java server and skip what `ScienceWorldEnv.step` computes for its
info dict (the valid-action list alone costs ~118 ms a step); `valid_actions()` computes
that list only when asked."""

from __future__ import annotations

from typing import Any

from evu_programs.envs.base import EpisodeStart, StepResult, Task
from evu_programs.envs.scienceworld import engines
from evu_programs.envs.scienceworld.engines import LoadKey
from evu_programs.envs.scienceworld.state import world_state_from_tree
from evu_programs.envs.state import WorldState

__all__ = ["ScienceWorldTextEnv", "INVALID_MARKERS", "SIMPLIFICATION"]

SIMPLIFICATION = "easy"  # the paper's runs: teleport, open doors and containers
INVALID_MARKERS = ("No known action matches that input", "Ambiguous request", "Nothing happens")


class ScienceWorldTextEnv:
    """One ScienceWorld engine (a simulator, in a JVM it may share: `simulator.py`). Success =
    the task completed with score 100.

    The engine is bound at first use (`engine`), from the background starts of
    `evu_programs.envs.scienceworld.engines` when there are any. A reset loads the task once
    (the package's `reset()` would load a second time), and not at all when the engine holds
    the task freshly loaded and not yet played, or when a spare engine does (then the env
    trades its engine for the spare). A background load also takes the task's first look, so the
    reset then makes no call to the JVM at all."""

    def __init__(
        self,
        jvm_heap: str | None = "384m",
        simplification: str = SIMPLIFICATION,
        expert_failure_rate: float = 0.0,
        expert_seed: int = 0,
    ):
        from evu_programs.envs.scienceworld.expert import expert_settings

        self.jvm_heap = jvm_heap
        self.simplification = simplification
        self.expert = expert_settings(
            {"expert_failure_rate": expert_failure_rate, "expert_seed": expert_seed}
        )
        self._engine: Any = None  # scienceworld's ScienceWorldEnv (untyped)
        self._fresh: LoadKey | None = None  # the task loaded and not stepped since, if any
        self._score = 0.0

    @property
    def engine(self) -> Any:  # scienceworld's ScienceWorldEnv
        """The JVM behind this env (started, or taken from the background starts, on first use)."""
        if self._engine is None:
            self._engine, self._fresh = engines.take(self.jvm_heap)
        return self._engine

    def _key(self, task: Task) -> LoadKey:
        return (task.name, int(task.variation), self.simplification)

    def _load(self, key: LoadKey, gold: bool = False) -> None:
        engines.load(self.engine, key, gold)
        self._fresh = key

    def reset(self, task: Task) -> EpisodeStart:
        key = self._key(task)
        engines.reached(key)
        if self._engine is not None and not self._engine.jvm.alive():
            # its JVM died, e.g. with another engine it served: this env takes a new engine
            engine, self._engine, self._fresh = self._engine, None, None
            engines.release(engine)
        if self._engine is None:
            self._engine, self._fresh = engines.take(self.jvm_heap, key)
        if self._fresh != key:
            traded = engines.swap(self._engine, self.jvm_heap, key)  # a spare engine that loaded it
            if traded is None:
                self._load(key)
            else:
                self._engine = traded
        self._fresh = None
        engine = self._engine
        engine.lastStepScore = 0
        self._score = 0.0
        # the first look, taken here unless a background load took it already
        goal, observation = engines.opening(engine, key) or engines.first_look(engine)
        return EpisodeStart(goal=goal, observation=observation)

    def step(self, action: str) -> StepResult:
        self._fresh = None
        server = self.engine.server
        observation = server.step(action)
        score = float(round(100 * server.getScore()))
        completed = bool(server.getCompleted())
        reward, self._score = score - self._score, score
        valid = not any(marker in observation for marker in INVALID_MARKERS)
        return StepResult(
            observation=observation,
            reward=reward,
            done=completed or score < 0,
            score=score,
            success=completed and score >= 100,
            valid=valid,
        )

    def valid_actions(self) -> list[str]:
        return list(self.engine.get_valid_action_object_combinations())

    def world_state(self) -> WorldState:
        """The engine's object tree as a `WorldState` (a free call: the episode does not advance)."""
        return world_state_from_tree(self.engine.getObjectTree())

    def expert_actions(self, task: Task) -> list[str]:
        """The engine's gold path, with the expert's refused mistakes when its failure rate is
        above 0 (`scienceworld.expert`; played here to check each is refused). Reloads the task;
        call reset() afterwards."""
        from evu_programs.envs.scienceworld.expert import failing_path

        self._load(self._key(task), gold=True)  # leaves the task's start state loaded
        gold = list(self.engine.get_gold_action_sequence())
        if self.expert.failure_rate <= 0:
            return gold
        path = failing_path(self, task, gold, self.expert)
        self._fresh = None  # played: the next reset loads the task again
        return path

    def close(self) -> None:
        """Close the engine, and its JVM with its last engine (idempotent)."""
        engine, self._engine, self._fresh = self._engine, None, None
        if engine is not None:
            try:
                engines.release(engine)
            except Exception:  # the JVM may already be gone at interpreter exit
                pass

    def __enter__(self) -> ScienceWorldTextEnv:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
