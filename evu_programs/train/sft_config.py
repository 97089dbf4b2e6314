"""`SftConfig`: every setting of one SFT run, declared once.

`train_sft(config)` reads it, `evu train-sft` is generated from it (`cli/options.takes_config`),
`train_config.json` holds its dump under `"config"`, and the SFT comparison's training stage is
identified by that same dump, so a setting added here reaches all four without another edit."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from evu_programs.errors import EvuError
from evu_programs.program.config import PathText
from evu_programs.train.placement import Placement
from evu_programs.train.precision import check_precision
from evu_programs.train.recipes import with_recipe
from evu_programs.train.reporting import ReportTo

__all__ = ["SftConfig"]


class SftConfig(Placement, BaseModel):
    """What an SFT run trains on, from which base, and how (the output folder is given beside
    it), with where it runs and its memory savers (`Placement`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    data: PathText = Field(description="JSONL from `evu export --format messages|prompt-completion`")
    recipe: Literal["none", "paper"] = Field(
        default="none",
        description="paper: lr 1e-5, cosine schedule, 3 epochs (settings given beside it win); none: "
        "each setting's own default",
    )
    base_model: PathText = Field(
        default="smollm2-135m", description="smollm2-135m, a checkpoint folder (or hf:DIR) or a .gguf"
    )
    steps: int = Field(default=30, description="optimisation steps (unless --epochs is given)")
    epochs: int | None = Field(default=None, ge=1, description="passes over the data; replaces --steps")
    lr_schedule: Literal["linear", "constant", "cosine"] = Field(
        default="linear", description="learning-rate schedule over the run (linear: TRL's default decay to 0)"
    )
    learning_rate: float = Field(
        default=1e-4, description="learning rate", json_schema_extra={"flags": ["--lr"]}
    )
    batch_size: int = Field(
        default=2, description="samples per step", json_schema_extra={"flags": ["--batch"]}
    )
    grad_accum: int = Field(
        default=1,
        ge=1,
        description="micro-batches summed into one optimiser step: each step sees batch x grad-accum "
        "samples per process (TRL's gradient_accumulation_steps)",
    )
    max_length: int = Field(default=2048, description="longer samples are dropped, not cut")
    checkpoint_every: int = Field(
        default=0,
        ge=0,
        description="save a resumable checkpoint (the Trainer's: weights, optimiser, scheduler, RNG) "
        "every N steps, keeping the last (0: none); --resume continues from it",
    )
    seed: int = Field(default=0, description="shuffling and initialisation seed")
    precision: str = Field(
        default="auto",
        description="auto (bf16 where the device computes it natively; on CUDA without it fp16), fp32, "
        "bf16 or fp16 (CUDA)",
    )
    report_to: ReportTo = Field(
        default_factory=lambda: ["none"],
        description="where TRL also logs each step: none, tensorboard (OUT/logs) or wandb (where "
        "installed; WANDB_MODE, WANDB_PROJECT and WANDB_DIR apply), or several",
    )

    @model_validator(mode="before")
    @classmethod
    def _recipe(cls, data: Any) -> Any:
        return with_recipe(data, "sft", cls.model_fields)

    @field_validator("precision")
    @classmethod
    def _precision(cls, value: str) -> str:
        check_precision(value)  # its own one-line EvuError, which pydantic lets through
        return value

    @model_validator(mode="after")
    def _ranges(self) -> SftConfig:
        if self.steps < 1 or self.batch_size < 1 or self.max_length < 16 or self.learning_rate <= 0:
            raise EvuError("steps and batch must be >= 1, max-length >= 16 and lr > 0")
        return self

    def identity(self, data: Any) -> dict[str, Any]:
        """This config's dump with `data` (a path) replaced by what identifies the data (the
        identity of the stage that wrote it): how the SFT comparison names a training stage.
        Where the run logs (`report_to`) and how often it checkpoints (`checkpoint_every`) train
        nothing different, so they are left out, and so is `grad_accum` at 1 (every run before
        the setting existed trained so: their stages stay found)."""
        left_out = {"report_to", "checkpoint_every"} | ({"grad_accum"} if self.grad_accum == 1 else set())
        return {**self.model_dump(mode="json", exclude=left_out), "data": data}
