"""`VirtualHomeSpec`: what the framework needs to know about VirtualHome, without starting it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from evu_programs.envs.base import ActionTemplate, EnvSpec, Task
from evu_programs.envs.virtualhome import dataset
from evu_programs.envs.virtualhome.actions import action_templates
from evu_programs.envs.virtualhome.naming import ALIASES
from evu_programs.errors import EvuError, UnknownNameError

__all__ = ["VirtualHomeSpec", "DEFAULT_MAX_STEPS"]

DEFAULT_MAX_STEPS = 40


class VirtualHomeSpec(EnvSpec):
    """VirtualHome household activities on the evolving-graph simulator of `virtualhome-eval`.

    One task per shipped program of scene TrimmedTestScene1 (518); goal = title and
    description; start = the program's initial graph; success = every goal condition derived
    from the program's final graph holds (`goals.py`). Splits: see `dataset.py`.
    """

    name = "virtualhome"
    description = (
        "VirtualHome programs (TrimmedTestScene1) on the evolving-graph simulator of virtualhome-eval"
    )
    splits = dataset.SPLITS
    versioned_packages = ("virtualhome-eval",)
    lists_valid_actions = False

    def __init__(self, max_steps: int = DEFAULT_MAX_STEPS) -> None:
        self.max_steps = max_steps

    def make_env(self, **options: Any):
        """A fresh env (needs the virtualhome extra). It takes no options."""
        if options:
            raise EvuError(f"the virtualhome env takes no options; got: {', '.join(sorted(options))}")
        from evu_programs.envs.virtualhome.env import VirtualHomeEnv

        return VirtualHomeEnv()

    def task(self, locator: str, split: str | None = None) -> Task:
        """The task of program `locator` (a stem such as "file628_2" or "<batch>/<stem>")."""
        program = dataset.program(locator)
        same_title = [p for p in dataset.programs() if p.title == program.title]
        return Task(
            id=f"virtualhome/{program.stem}",
            env=self.name,
            name=program.stem,
            variation=same_title.index(program),
            split=split if split is not None else dataset.split_of(program.locator),
            task_type=program.title,
            max_steps=self.max_steps,
            goal=program.goal,
            data={"program": program.locator, "scene": dataset.SCENE},
        )

    def tasks(self, split: str, split_file: Path | None = None) -> list[Task]:
        """Tasks of `split` in title then file order, or those a split file lists (see `dataset`)."""
        if split_file is not None:
            return [self.task(name, split or split_file.stem) for name in dataset.read_split_file(split_file)]
        if split not in self.splits:
            raise UnknownNameError("virtualhome split", split, self.splits)
        return [
            self.task(p.locator, split) for p in dataset.programs() if dataset.split_of(p.locator) == split
        ]

    def action_templates(self) -> list[ActionTemplate]:
        """The command forms of our action table (the same table the env parses with)."""
        return action_templates()

    def template_context(self) -> dict[str, Any]:
        """Variables for `templates/virtualhome/instructions.jinja` besides `action_templates`."""
        from evu_programs.envs.virtualhome.observe import NOTHING_HAPPENS

        return {
            "invalid_feedback": NOTHING_HAPPENS,
            "aliases": {
                word: [c.replace("_", " ") for c in classes]
                for word, classes in ALIASES.items()
                if word in ("fridge", "tv", "kitchen", "living room")
            },
        }
