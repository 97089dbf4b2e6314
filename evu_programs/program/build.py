"""`build()`: a variant name (or object) and an env name (or spec) -> a runnable program."""

from __future__ import annotations

from typing import Any

from evu_programs.envs.base import EnvSpec
from evu_programs.envs.registry import get_spec
from evu_programs.program.agent import EvuProgram
from evu_programs.program.variants import Variant, get_variant

__all__ = ["build"]


def build(
    variant: str | Variant,
    env: str | EnvSpec = "scienceworld",
    mode: str = "fused",
    *,
    history: int | None = None,
    strict_estimate: bool = True,
    max_steps: int | None = None,
    adapter: str = "text",
    constrain: str = "none",
    env_options: dict[str, Any] | None = None,
) -> EvuProgram:
    """Compose `variant` for `env` into a `dspy.Module`; binds no LM (configure one with DSPy).

    Args:
        variant: a registered name such as "react+evu", or a `Variant` you built.
        env: an env name ("scienceworld", "alfworld", "virtualhome") or an `EnvSpec`.
        mode: "fused" (one LM call per env step) or "chained" (one call per composition step).
        history: how many past turns the prompt keeps (None = all).
        strict_estimate: in chained mode, Estimate does not see the new observation.
        max_steps: cap on every task's own step limit.
        adapter: "text" (labelled text, default), "chat" or "json" (DSPy's adapters).
        constrain: decoding constraint "none", "format" or "actions".
        env_options: passed to the env's constructor (e.g. {"jvm_heap": "256m"}).
    """
    spec = env if isinstance(env, EnvSpec) else get_spec(env)
    chosen = variant if isinstance(variant, Variant) else get_variant(variant)
    return EvuProgram(
        chosen,
        spec,
        mode=mode,
        history=history,
        strict_estimate=strict_estimate,
        max_steps=max_steps,
        adapter=adapter,
        constrain=constrain,
        env_options=env_options,
    )
