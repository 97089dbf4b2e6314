"""ScienceWorld behind the `TextEnv` protocol."""

from evu_programs.envs.scienceworld.spec import ScienceWorldSpec, normalise_task_name

SPEC = ScienceWorldSpec()

__all__ = ["SPEC", "ScienceWorldSpec", "normalise_task_name"]
