"""`ProgramConfig`: every knob that shapes a built program, declared once.

`build()`, `EvuProgram`, the run configuration (which extends this model), the manifest, the CLI
options and the bench settings all read their fields from here, so a new knob is one field."""

from __future__ import annotations

import os
import types
import typing
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator

from evu_programs.envs.base import EnvSpec
from evu_programs.errors import EvuError, UnknownNameError
from evu_programs.planning.settings import MctsSettings, check_searchable

__all__ = [
    "ProgramConfig",
    "PLANNER_FIELDS",
    "TaskChoice",
    "LMSettings",
    "MODES",
    "CONSTRAINTS",
    "ADAPTER_NAMES",
    "PLANNERS",
    "validated",
    "choices",
    "PathText",
    "NamedChoices",
]

Mode = Literal["fused", "chained"]
ConstraintName = Literal["none", "format", "actions"]
AdapterName = Literal["text", "brief", "chat", "json"]
PlannerName = Literal["none", "mcts"]
MODES: tuple[str, ...] = typing.get_args(Mode)
CONSTRAINTS: tuple[str, ...] = typing.get_args(ConstraintName)
ADAPTER_NAMES: tuple[str, ...] = typing.get_args(AdapterName)
PLANNERS: tuple[str, ...] = typing.get_args(PlannerName)
#: The adapters that write labelled lines, which a decoding grammar can constrain.
LABELLED_ADAPTERS: tuple[str, ...] = ("text", "brief")


#: A file or folder setting: accepts a `Path`, kept as text (the manifest is JSON).
PathText = Annotated[str, BeforeValidator(lambda v: os.fspath(v) if isinstance(v, os.PathLike) else v)]


def choices(annotation: Any) -> tuple[str, ...]:
    """The values of a `Literal` annotation (`Literal[...] | None` too); () for any other type."""
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        return tuple(v for arg in typing.get_args(annotation) for v in choices(arg))
    return typing.get_args(annotation) if typing.get_origin(annotation) is Literal else ()


class NamedChoices(BaseModel):
    """A model whose `Literal` fields refuse an unknown value with `UnknownNameError` ("unknown
    mode 'x'; valid: chained, fused"), however the model is made (`validated()`, a direct call, a
    manifest read back), instead of pydantic's multi-line error. The name in the message is the
    field's, or its `json_schema_extra={"kind": ...}`."""

    @model_validator(mode="wrap")
    @classmethod
    def _named_choices(cls, data: Any, handler: Any) -> Any:
        try:
            return handler(data)
        except ValidationError as exc:
            for error in exc.errors():
                field = cls.model_fields.get(str(error["loc"][0])) if error["loc"] else None
                if error["type"] == "literal_error" and field is not None and isinstance(error["input"], str):
                    extra = field.json_schema_extra if isinstance(field.json_schema_extra, dict) else {}
                    kind = str(extra.get("kind", error["loc"][0]))
                    # not a ValueError: pydantic lets it through as is
                    raise UnknownNameError(kind, error["input"], choices(field.annotation)) from None
            raise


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


class ProgramConfig(NamedChoices):
    """How a variant is composed and played (not which LM plays it, nor on which tasks)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    variant: str = Field(
        default="react+evu",
        description="a registered variant (see `evu variants`) or an import path `pkg.module:name`",
    )
    env: str = Field(default="scienceworld", description="an environment (see `evu envs`)")
    mode: Mode = Field(default="fused", description="fused (one LM call per step) or chained (one per step)")
    history: int | None = Field(
        default=None, ge=0, description="past turns kept in the prompt (default: all)"
    )
    strict_estimate: bool = Field(
        default=True, description="chained mode: Estimate does not see the new observation"
    )
    max_steps: int | None = Field(default=None, ge=1, description="cap on every task's own step limit")
    adapter: AdapterName = Field(
        default="text",
        description="text (labelled lines), brief (labelled lines under a system message of the "
        "reply format alone: for models trained on it), chat or json (DSPy's adapters)",
    )
    constrain: ConstraintName | None = Field(
        default=None,
        description="decoding constraint: none, format or actions (default: actions for the "
        "embedded model, none otherwise)",
        json_schema_extra={"kind": "constraint"},
    )
    env_options: Annotated[dict[str, Any], BeforeValidator(lambda v: {} if v is None else v)] = Field(
        default_factory=dict, description="passed to the env's constructor, as KEY=VALUE"
    )
    planner: PlannerName = Field(
        default="none",
        description="none, or mcts: LLM-MCTS over worlds sampled from what the agent saw, the "
        "program's LM as policy and place prior (virtualhome)",
    )
    mcts_simulations: int = Field(default=8, ge=1, description="--planner mcts: simulations per real step")
    mcts_depth: int = Field(
        default=4, ge=1, description="--planner mcts: simulated steps below the real state"
    )
    mcts_exploration: float = Field(
        default=1.0, ge=0, description="--planner mcts: PUCT exploration constant"
    )
    mcts_proposals: int = Field(
        default=3, ge=1, description="--planner mcts: LM proposals drawn at each node (the root included)"
    )
    mcts_temperature: float = Field(
        default=0.7, ge=0, description="--planner mcts: sampling temperature of the proposals after the first"
    )
    mcts_seed: int = Field(default=0, description="--planner mcts: seed of the world sampling")

    @property
    def constraint_kind(self) -> str:
        """The constraint as chosen, `none` when left to a default nobody resolved."""
        return self.constrain or "none"

    def program_fields(self) -> dict[str, Any]:
        """This config's `ProgramConfig` fields only (a run config holds more)."""
        return {name: getattr(self, name) for name in ProgramConfig.model_fields}

    def check(self) -> None:
        """Combinations no single field can judge."""
        if self.constraint_kind != "none" and self.adapter not in LABELLED_ADAPTERS:
            raise EvuError(
                f"--constrain {self.constraint_kind} needs the text or brief adapter "
                "(the grammar is labelled text)"
            )

    def check_env(self, spec: EnvSpec) -> None:
        """Settings the env must allow: a planner only where episodes can be searched."""
        check_searchable(spec, self.planner)

    def mcts_settings(self) -> MctsSettings:
        """The `mcts_*` fields as the search reads them."""
        return MctsSettings(
            simulations=self.mcts_simulations,
            depth=self.mcts_depth,
            exploration=self.mcts_exploration,
            proposals=self.mcts_proposals,
            temperature=self.mcts_temperature,
            seed=self.mcts_seed,
        )


#: The planner's settings: a verb that plays no search (train-grpo, annotate) leaves them out
#: of its options.
PLANNER_FIELDS: tuple[str, ...] = tuple(
    n for n in ProgramConfig.model_fields if n == "planner" or n.startswith("mcts_")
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
