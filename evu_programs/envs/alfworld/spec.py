"""`AlfworldSpec`: what the framework needs to know about ALFWorld, without starting it."""

from __future__ import annotations

from functools import cached_property
from pathlib import Path
from typing import Any

from evu_programs.envs.alfworld.env import NOTHING_HAPPENS, AlfworldEnv
from evu_programs.envs.alfworld.expert import expert_settings
from evu_programs.envs.alfworld.layout import SPLIT_DIRS
from evu_programs.envs.alfworld.loader import DEFAULT_MAX_STEPS, load_split, load_split_file
from evu_programs.envs.base import ActionTemplate, EnvSpec, Task

__all__ = ["AlfworldSpec", "SPEC", "TASK_TYPE_SUMMARIES"]

#: One line per task type, in our words, for prompts and reports.
TASK_TYPE_SUMMARIES: dict[str, str] = {
    "pick_and_place_simple": "find an item and leave it in or on a given receptacle",
    "look_at_obj_in_light": "pick up an item and switch on a lamp while holding it",
    "pick_clean_then_place_in_recep": "wash an item in a sink basin, then put it in place",
    "pick_heat_then_place_in_recep": "warm an item in the microwave, then put it in place",
    "pick_cool_then_place_in_recep": "chill an item in the fridge, then put it in place",
    "pick_two_obj_and_place": "put two items of the same kind in or on one receptacle",
}


class AlfworldSpec(EnvSpec):
    """ALFWorld text games (alfworld 0.4 engine), from `alfworld-download` data or our generator.

    Splits: `train`, `seen` (= valid_seen, 140 downloaded games), `unseen` (= valid_unseen, 134).
    Data is read from `$ALFWORLD_DATA/json_2.1.1/` (default `~/.cache/alfworld`). Success is
    the engine's `won`. `max_steps` is the step limit put on every task (default 40).
    """

    name = "alfworld"
    description = "ALFWorld household tasks as text games (TextWorld PDDL engine, planner expert)"
    splits = tuple(SPLIT_DIRS)
    versioned_packages = ("alfworld", "textworld")
    cli = "evu_programs.cli.alfworld:app"
    lists_valid_actions = True

    def __init__(self, max_steps: int = DEFAULT_MAX_STEPS) -> None:
        self.max_steps = max_steps

    def make_env(self, **options: Any) -> AlfworldEnv:
        """A fresh engine-backed env; the engine starts on the first `reset`. Options: `expert`
        (`planner` or `search`), `expert_failure_rate`, `expert_seed` (see `alfworld.expert`)."""
        return AlfworldEnv(expert=expert_settings(options))

    def manifest_facts(self, **options: Any) -> dict[str, Any]:
        """The expert settings, defaults filled in; refuses a bad or unknown option in one line."""
        return expert_settings(options).env_options()

    def tasks(self, split: str, split_file: Path | None = None) -> list[Task]:
        """Tasks of `split`, or those listed in `split_file` (see `loader.load_split_file`)."""
        if split_file is not None:
            return load_split_file(split_file, split, max_steps=self.max_steps)
        return load_split(split, max_steps=self.max_steps)

    @cached_property
    def _templates(self) -> list[ActionTemplate]:
        from evu_programs.envs.alfworld._engine import load_alfworld
        from evu_programs.envs.alfworld.grammar import action_templates_from_files

        info = load_alfworld().info
        return action_templates_from_files(Path(info.ALFRED_TWL2_PATH), Path(info.ALFRED_PDDL_PATH))

    def action_templates(self) -> list[ActionTemplate]:
        """The command lines of the installed engine's grammar (needs the alfworld extra)."""
        return list(self._templates)

    def template_context(self) -> dict[str, Any]:
        """Variables for `templates/alfworld/*.jinja` besides `action_templates`."""
        return {
            "invalid_feedback": NOTHING_HAPPENS,
            "task_types": dict(TASK_TYPE_SUMMARIES),
            "placeholders": {"OBJ": "an item such as mug 2", "RECEP": "a receptacle such as cabinet 3"},
        }


SPEC = AlfworldSpec()
