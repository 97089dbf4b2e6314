"""The real ScienceWorld engine behind `TextEnv`.

Steps go straight to the Java server and skip what `ScienceWorldEnv.step` computes for its
info dict (the valid-action list alone costs ~118 ms a step); `valid_actions()` computes
that list only when asked."""

from __future__ import annotations

import os
import threading
from typing import Any

from evu_programs.envs.base import EpisodeStart, StepResult, Task
from evu_programs.envs.scienceworld.state import world_state_from_tree
from evu_programs.envs.state import WorldState

__all__ = ["ScienceWorldTextEnv", "INVALID_MARKERS", "SIMPLIFICATION"]

SIMPLIFICATION = "easy"  # the paper's runs: teleport, open doors and containers
INVALID_MARKERS = ("No known action matches that input", "Ambiguous request", "Nothing happens")
_JVM_START = threading.Lock()


def _start_engine(jvm_heap: str | None):
    from scienceworld import ScienceWorldEnv

    with _JVM_START:  # JAVA_TOOL_OPTIONS is read by the JVM at launch; keep it local to this start
        previous = os.environ.get("JAVA_TOOL_OPTIONS")
        if jvm_heap:
            os.environ["JAVA_TOOL_OPTIONS"] = f"-Xmx{jvm_heap}"
        try:
            return ScienceWorldEnv("", envStepLimit=10**9)
        finally:
            if previous is None:
                os.environ.pop("JAVA_TOOL_OPTIONS", None)
            else:
                os.environ["JAVA_TOOL_OPTIONS"] = previous


class ScienceWorldTextEnv:
    """One ScienceWorld JVM. Success = the task completed with score 100."""

    def __init__(self, jvm_heap: str | None = "384m", simplification: str = SIMPLIFICATION):
        self.engine = _start_engine(jvm_heap)
        self.simplification = simplification
        self._loaded: tuple[str, int, bool] | None = None
        self._score = 0.0

    def _load(self, task: Task, gold: bool = False) -> None:
        self.engine.load(task.name, task.variation, self.simplification, generateGoldPath=gold)
        self._loaded = (task.name, task.variation, gold)

    def reset(self, task: Task) -> EpisodeStart:
        if self._loaded is None or self._loaded[:2] != (task.name, task.variation):
            self._load(task)
        self.engine.server.reset()
        self.engine.lastStepScore = 0
        self._score = 0.0
        observation = self.engine.server.step("look around")
        return EpisodeStart(goal=self.engine.server.getTaskDescription(), observation=observation)

    def step(self, action: str) -> StepResult:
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
        """The engine's gold path (reloads the task; call reset() afterwards)."""
        self._load(task, gold=True)
        return list(self.engine.get_gold_action_sequence())

    def close(self) -> None:
        try:
            self.engine.close()
        except Exception:  # the JVM may already be gone at interpreter exit
            pass
        self.engine.close = lambda: None  # its __del__ would close (and complain) a second time

    def __enter__(self) -> ScienceWorldTextEnv:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
