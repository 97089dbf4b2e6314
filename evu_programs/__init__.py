"""EVU programs: Estimate-Verify-Update agents for text embodied environments, built on DSPy.

import evu_programs as evu
program = evu.build("react+evu", env="scienceworld", mode="fused")
tasks = evu.tasks("scienceworld", split="unseen")
pred = program(task=tasks[0])   # uses the LM configured with dspy.configure(...)
"""

import os

# LiteLLM must not fetch its cost map over the network (a process doing so was seen to abort).
os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

from evu_programs.envs.base import ActionTemplate, EnvSpec, EpisodeStart, StepResult, Task, TextEnv  # noqa: E402
from evu_programs.envs.registry import env_names, get_spec, make_env, tasks  # noqa: E402
from evu_programs.errors import EvuError, MissingDataError, MissingDependencyError, UnknownNameError  # noqa: E402
from evu_programs.export.export import export  # noqa: E402  (binds `export` to the function)
from evu_programs.optimize.api import optimize  # noqa: E402  (the function shadows its subpackage)
from evu_programs.program.agent import EvuProgram  # noqa: E402
from evu_programs.program.build import build  # noqa: E402
from evu_programs.program.config import ProgramConfig  # noqa: E402
from evu_programs.program.steps import Step  # noqa: E402
from evu_programs.program.variants import (  # noqa: E402
    Variant,
    base_steps,
    custom_variant,
    get_variant,
    intervention_steps,
    register_variant,
    variant_info,
    variants,
)
from evu_programs.records import EpisodeRecord, LMCall, StepRecord  # noqa: E402
from evu_programs.runs.config import RunConfig, RunManifest  # noqa: E402

__all__ = [
    "ActionTemplate",
    "EnvSpec",
    "EpisodeRecord",
    "EpisodeStart",
    "EvuError",
    "EvuProgram",
    "LMCall",
    "MissingDataError",
    "MissingDependencyError",
    "ProgramConfig",
    "RunConfig",
    "RunManifest",
    "Step",
    "StepRecord",
    "StepResult",
    "Task",
    "TextEnv",
    "UnknownNameError",
    "Variant",
    "annotate",
    "base_steps",
    "build",
    "custom_variant",
    "env_names",
    "export",
    "get_spec",
    "get_variant",
    "intervention_steps",
    "make_env",
    "optimize",
    "register_variant",
    "run",
    "tasks",
    "variant_info",
    "train_sft",
    "variants",
]


def __getattr__(name: str):
    # `run` pulls in the runner (and LiteLLM through dspy.LM); load it on first use.
    if name == "run":
        from evu_programs.runs.runner import run

        return run
    if name == "annotate":  # expert annotation plays through the runner; load it on first use
        from evu_programs.export.annotate import annotate

        return annotate
    if name == "train_sft":  # the training recipe (the `train` extra); nothing heavy until called
        from evu_programs.train.sft import train_sft

        return train_sft
    raise AttributeError(name)
