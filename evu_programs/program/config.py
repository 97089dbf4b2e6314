"""`ProgramConfig`: every knob that shapes a built program, declared once.

`build()`, `EvuProgram`, the run configuration (which extends this model), the manifest, the CLI
options and the bench settings all read their fields from here, so a new knob is one field."""

from __future__ import annotations

import os
from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, field_validator

from evu_programs.errors import EvuError, UnknownNameError

__all__ = [
    "ProgramConfig",
    "TaskChoice",
    "LMSettings",
    "MODES",
    "CONSTRAINTS",
    "ADAPTER_NAMES",
    "validated",
    "PathText",
]

MODES = ("fused", "chained")
CONSTRAINTS = ("none", "format", "actions")
ADAPTER_NAMES = ("text", "chat", "json")


#: A file or folder setting: accepts a `Path`, kept as text (the manifest is JSON).
PathText = Annotated[str, BeforeValidator(lambda v: os.fspath(v) if isinstance(v, os.PathLike) else v)]


def _one_of(kind: str, value: str, valid: tuple[str, ...]) -> str:
    if value not in valid:
        raise UnknownNameError(kind, value, valid)  # not a ValueError: pydantic lets it through as is
    return value


def validated(model: type[BaseModel], /, **values: Any) -> Any:
    """`model(**values)`, with a validation failure turned into a one-line `EvuError`."""
    try:
        return model(**values)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or model.__name__
        if first["type"] == "extra_forbidden":
            raise EvuError(f"unknown setting {where!r}; known: {', '.join(model.model_fields)}") from None
        shown = first.get("input")
        raise EvuError(f"invalid {where} {shown!r}: {first['msg']}") from None


class ProgramConfig(BaseModel):
    """How a variant is composed and played (not which LM plays it, nor on which tasks)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    variant: str = Field(
        default="react+evu",
        description="a registered variant (see `evu variants`) or an import path `pkg.module:name`",
    )
    env: str = Field(default="scienceworld", description="an environment (see `evu envs`)")
    mode: str = Field(default="fused", description="fused (one LM call per step) or chained (one per step)")
    history: int | None = Field(
        default=None, ge=0, description="past turns kept in the prompt (default: all)"
    )
    strict_estimate: bool = Field(
        default=True, description="chained mode: Estimate does not see the new observation"
    )
    max_steps: int | None = Field(default=None, ge=1, description="cap on every task's own step limit")
    adapter: str = Field(default="text", description="text (labelled lines), chat or json (DSPy's adapters)")
    constrain: str | None = Field(
        default=None,
        description="decoding constraint: none, format or actions (default: actions for the "
        "embedded model, none otherwise)",
    )
    env_options: Annotated[dict[str, Any], BeforeValidator(lambda v: {} if v is None else v)] = Field(
        default_factory=dict, description="passed to the env's constructor, as KEY=VALUE"
    )

    @field_validator("mode")
    @classmethod
    def _mode(cls, value: str) -> str:
        return _one_of("mode", value, MODES)

    @field_validator("adapter")
    @classmethod
    def _adapter(cls, value: str) -> str:
        return _one_of("adapter", value, ADAPTER_NAMES)

    @field_validator("constrain")
    @classmethod
    def _constrain(cls, value: str | None) -> str | None:
        return None if value is None else _one_of("constraint", value, CONSTRAINTS)

    @property
    def constraint_kind(self) -> str:
        """The constraint as chosen, `none` when left to a default nobody resolved."""
        return self.constrain or "none"

    def program_fields(self) -> dict[str, Any]:
        """This config's `ProgramConfig` fields only (a run config holds more)."""
        return {name: getattr(self, name) for name in ProgramConfig.model_fields}

    def check(self) -> None:
        """Combinations no single field can judge."""
        if self.constraint_kind != "none" and self.adapter != "text":
            raise EvuError(
                f"--constrain {self.constraint_kind} needs the text adapter (the grammar is labelled text)"
            )


class TaskChoice(BaseModel):
    """Which tasks of a split: a list file instead of the split's own, and a cap."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    split_file: PathText | None = Field(default=None, description="JSON list of [task, variation] pairs")
    limit: int | None = Field(default=None, ge=1, description="only the first N tasks")


class LMSettings(BaseModel):
    """How LM calls are made and cached (DSPy's and LiteLLM's own settings), and whether env
    transitions are cached beside them."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    engine: str | None = Field(default=None, description="DSPy transport: auto or litellm")
    retries: int = Field(default=3, ge=0, description="LM call retries (DSPy/LiteLLM's own)")
    timeout: float | None = Field(default=None, gt=0, description="seconds before an LM call is abandoned")
    cache_dir: PathText | None = Field(
        default=None, description="DSPy disk cache (default: EVU_CACHE_DIR or ~/.cache)"
    )
    env_cache: bool = Field(
        default=True,
        description="store and replay a deterministic env's steps (ScienceWorld) in the cache dir's envs/",
    )
