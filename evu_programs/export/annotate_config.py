"""`AnnotateConfig`: every setting of `annotate()` and `evu annotate`, declared once (light to
import: the CLI is generated from it before DSPy loads)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from evu_programs.errors import EvuError
from evu_programs.program.config import validated
from evu_programs.runs.config import RunConfig

__all__ = ["ANNOTATORS", "AnnotateConfig", "annotate_config"]

#: Who writes the non-action fields: an LM asked per step, or the env's true state.
ANNOTATORS = {
    "lm": "expert actions (TextEnv.expert_actions), other fields written by the LM",
    "env": "expert actions (TextEnv.expert_actions), other fields written from the env's true state "
    "(no LM; evu_programs.export.grounded)",
}


class AnnotateConfig(RunConfig):
    """Everything `annotate()` needs besides the output folder: `evu run`'s settings, the split
    defaulting to train, the model to none (the embedded one writes, or the LM configured in
    DSPy), and who writes the other fields."""

    split: str = Field(default="train", description="a split of the env, e.g. train")
    model: str | None = Field(  # type: ignore[assignment]
        default=None,
        description="the LM that writes the other fields: 'local' (embedded) or a LiteLLM model "
        "string (default: the LM configured in DSPy, else local; none with --annotator env)",
    )
    annotator: Literal["lm", "env"] = Field(
        default="lm", description="lm: an LM writes the other fields; env: the env's true state does (no LM)"
    )
    filler_tokenizer: str | None = Field(
        default=None,
        description="--annotator env: match react+filler's filler to EVU's fields in this base model's "
        "tokens (a name or checkpoint folder; the loss counts tokens); none: in characters",
    )


def annotate_config(config: AnnotateConfig | None = None, **overrides: Any) -> AnnotateConfig:
    """`config`, then `overrides` (any `AnnotateConfig` field), as one validated config."""
    values = {**(config.model_dump() if config else {}), **overrides}
    found: AnnotateConfig = validated(AnnotateConfig, **values)  # an unknown annotator: one line
    if found.filler_tokenizer and found.annotator != "env":
        raise EvuError("--filler-tokenizer sizes the env annotator's filler: it needs --annotator env")
    if found.planner != "none":
        raise EvuError(f"annotate plays the expert's path: --planner {found.planner} is not used there")
    return found
