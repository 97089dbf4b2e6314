"""ALFWorld: the real text engine over downloaded or generated games.

Importing this package does not import alfworld or textworld; they are loaded on first use,
and a missing install raises `MissingDependencyError` with the install command.
"""

from __future__ import annotations

from evu_programs.envs.alfworld.difficulty import difficulty_label
from evu_programs.envs.alfworld.env import NOTHING_HAPPENS, AlfworldEnv
from evu_programs.envs.alfworld.generate import generate_games
from evu_programs.envs.alfworld.grammar import expressible
from evu_programs.envs.alfworld.layout import TASK_TYPES
from evu_programs.envs.alfworld.spec import SPEC, AlfworldSpec

__all__ = [
    "SPEC",
    "AlfworldSpec",
    "AlfworldEnv",
    "NOTHING_HAPPENS",
    "TASK_TYPES",
    "difficulty_label",
    "expressible",
    "generate_games",
]
