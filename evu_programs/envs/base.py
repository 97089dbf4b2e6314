"""The contract between the agent and any text environment.

The agent only ever sees `TextEnv`; concrete environments live in their own modules and are
reached through the registry (`evu_programs.envs.registry`)."""

from __future__ import annotations

import json
from abc import ABC, abstractmethod
from collections.abc import Hashable, Sequence
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from pydantic import BaseModel, ConfigDict, Field

from evu_programs.envs.state import WorldState

__all__ = ["Task", "EpisodeStart", "StepResult", "TextEnv", "EnvSpec", "ActionTemplate"]


class Task(BaseModel):
    """One episode to play: an environment's task and variation, with its step limit."""

    model_config = ConfigDict(frozen=True)

    id: str = Field(description="Unique per env, task and variation, e.g. 'scienceworld/find-plant/3'.")
    env: str
    name: str = Field(description="The env's own task name, e.g. 'find-plant'.")
    variation: int = 0
    split: str = ""
    task_type: str | None = Field(default=None, description="Category used in per-type reports.")
    max_steps: int = Field(default=40, description="The episode's step limit (the program enforces it).")
    goal: str | None = Field(default=None, description="Known before reset for some envs; else from reset().")
    generated: bool = Field(
        default=False, description="True for offline generated games, not benchmark data."
    )
    data: dict[str, Any] = Field(default_factory=dict, description="Env-specific locator, e.g. a game path.")


class EpisodeStart(BaseModel):
    """What reset() returns: the goal text and the first observation."""

    goal: str
    observation: str


class StepResult(BaseModel):
    """The outcome of one env.step(action)."""

    observation: str
    reward: float = 0.0
    done: bool = False
    score: float = Field(default=0.0, description="Cumulative env score after this step.")
    success: bool = Field(default=False, description="The task is completed (env-specific definition).")
    valid: bool = Field(default=True, description="The env accepted the action.")
    info: dict[str, Any] = Field(default_factory=dict)


class ActionTemplate(BaseModel):
    """One line of an env's action grammar, shown to the model."""

    template: str = Field(description="e.g. 'move OBJ to OBJ'")
    description: str = ""


@runtime_checkable
class TextEnv(Protocol):
    """A text environment the agent can play. Step limits are NOT enforced here."""

    def reset(self, task: Task) -> EpisodeStart: ...

    def step(self, action: str) -> StepResult: ...

    def valid_actions(self) -> list[str]:
        """The actions valid in the current state (may be costly to compute)."""
        ...

    def expert_actions(self, task: Task) -> list[str]:
        """An action sequence that solves `task` from its start state."""
        ...

    def close(self) -> None: ...


class EnvSpec(ABC):
    """Everything the framework needs to know about one environment, without starting it."""

    name: str
    description: str
    splits: tuple[str, ...]
    #: True when `valid_actions()` is cheap and the prompt should list them each step.
    lists_valid_actions: bool = False
    #: True when a planner may search this env's episodes: the spec then has
    #: `search_belief(env)`, which returns a tracker of what the agent saw that draws simulator
    #: copies from it (`evu_programs.envs.search`).
    searchable: bool = False
    #: Distributions whose versions a run's manifest records (the env's engine and its data).
    versioned_packages: tuple[str, ...] = ()
    #: Import path (`module:attribute`) of a typer app with this env's own commands, mounted
    #: by the CLI as `evu <name> ...`; None when the env has none.
    cli: str | None = None

    def __deepcopy__(self, memo: dict[int, Any]) -> EnvSpec:
        """A spec describes an env and starts none: copies of a program share it."""
        return self

    @property
    def instructions_template(self) -> str:
        """The jinja2 template (under `templates/`) of this env's fixed rules and action grammar."""
        return f"{self.name}/instructions.jinja"

    @abstractmethod
    def make_env(self, **options: Any) -> TextEnv:
        """Start a fresh environment instance."""

    @abstractmethod
    def tasks(self, split: str, split_file: Path | None = None) -> list[Task]:
        """The tasks of a split (or of a `[task, variation]` list file)."""

    @abstractmethod
    def action_templates(self) -> list[ActionTemplate]:
        """The action grammar, taken from the installed environment."""

    def template_context(self) -> dict[str, Any]:
        """Extra variables for this env's jinja2 templates."""
        return {}

    def check(self) -> None:
        """Preflight, before any episode: raise an `EvuError` naming the fix when something the
        env needs outside Python (a runtime, a data directory) is missing. Default: nothing."""
        return None

    def known_tasks(self, split: str, split_file: Path | None = None) -> list[Task] | None:
        """`tasks(split, split_file)` when they can be read now without starting anything slow
        (a JVM, a scan of a data folder), else None: what an early start (`prestart` before the
        run's own task load) may use. Default: None, as `prestart` does nothing by default."""
        return None

    def prestart(self, n: int, tasks: Sequence[Task] = (), **options: Any) -> None:
        """Start up to `n` envs made with `options` in the background, ahead of `make_env`,
        the i-th one getting ready for `tasks[i]` where the env can (default: nothing; for
        envs whose start is slow, e.g. a JVM)."""
        return None

    def env_key(self, **options: Any) -> Hashable:
        """Envs with equal keys are interchangeable: an env made by `make_env(**options)` may be
        kept after an episode and handed to any later program with the same key."""
        return (type(self).__module__, type(self).__qualname__, self.name,
                json.dumps(options, sort_keys=True, default=repr))  # fmt: skip

    def transition_key(self, **options: Any) -> str | None:
        """For an env whose reset and steps are a function of the task and the actions so far:
        a string naming its dynamics under `options` (engine version, settings that change
        what it says), under which its transitions may be stored and replayed
        (`evu_programs.program.envcache`). None (the default): never replayed."""
        return None

    def expected_steps(self, task: Task) -> float:
        """A guess of how many steps an episode of `task` takes, used only to start the long
        episodes of a run first (`evu_programs.runs.dispatch`). Default: its step limit."""
        return float(task.max_steps)

    def world_state(self, env: TextEnv) -> WorldState | None:
        """The ground truth of `env`'s current state, read-only (used by the belief probes).

        The default asks the env for a `world_state()` method and returns None when it has none."""
        read = getattr(env, "world_state", None)
        return read() if callable(read) else None

    def manifest_facts(self, **options: Any) -> dict[str, Any]:
        """What a run's manifest records about this env under `options` (the env options), e.g.
        VirtualHome's goal source; defaults filled in, so a run without options says them too."""
        return {}
