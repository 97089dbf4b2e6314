"""`SftCompareConfig`: every setting of the SFT comparison, declared once.

The CLI's options (`evu experiment sft-compare --steps 2 ...`) and a TOML file
(`--config exp.toml`, the same keys) are both made from this model, and `experiment.json` in
the output folder records it. Stage identities are slices of it (see `stages.py`), so changing
an evaluation setting reuses the finished annotation and training."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from evu_programs.errors import EvuError

__all__ = ["SftCompareConfig", "load_config", "DECODINGS"]

DECODINGS = ("none", "actions")


class SftCompareConfig(BaseModel):
    """The SFT comparison: the same expert tasks annotated once per variant, the same base model
    trained on each with the same steps and seed, every model played on the same held-out tasks."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    env: str = Field(default="alfworld", description="the environment")
    train_split: str = Field(default="train", description="split whose expert paths are annotated")
    train_limit: int | None = Field(default=None, ge=1, description="only the first N train tasks")
    variants: list[str] = Field(
        default=["react", "react+evu"], description="the variants compared, one trained model each"
    )
    mode: Literal["fused", "chained"] = Field(default="fused", description="composition mode")
    annotator: Literal["env", "lm"] = Field(
        default="env", description="who writes the non-action fields: env (true state) or lm"
    )
    annotator_model: str | None = Field(default=None, description="with --annotator lm: the LM that writes")
    base_model: str = Field(
        default="smollm2-135m", description="smollm2-135m, a transformers checkpoint folder or a .gguf"
    )
    steps: int = Field(default=30, ge=1, description="optimisation steps per trained model")
    seed: int = Field(default=0, description="training seed (the same for every variant)")
    precision: Literal["auto", "fp32", "bf16"] = Field(
        default="auto", description="training precision: auto picks bf16 only where it runs natively"
    )
    learning_rate: float = Field(default=1e-4, gt=0, description="training learning rate")
    batch_size: int = Field(default=2, ge=1, description="training batch size")
    max_length: int = Field(default=2048, ge=16, description="longest training sample in tokens")
    eval_split: str = Field(default="unseen", description="the held-out split")
    eval_limit: int | None = Field(default=12, ge=1, description="only the first N held-out tasks")
    max_steps: int | None = Field(default=None, ge=1, description="step limit of a held-out episode")
    decodings: list[str] = Field(
        default=list(DECODINGS), description="decoding constraints evaluated: none and/or actions"
    )
    eval_base: bool = Field(default=True, description="also evaluate the untrained base model")
    probe: bool = Field(default=True, description="probe beliefs on the neglect cases of each run")
    max_cases: int | None = Field(default=8, ge=1, description="probe at most N cases per run")
    eval_engine: Literal["hf", "llama.cpp"] = Field(
        default="hf",
        description="what plays the held-out tasks: hf (transformers, in process) or llama.cpp "
        "(each checkpoint converted to an f16 GGUF and served by the embedded llama.cpp)",
    )
    workers: int = Field(default=1, ge=1, description="held-out episodes played in parallel")
    backend: Literal["threads", "ray"] = Field(default="threads", description="threads or ray")
    env_options: dict[str, Any] = Field(default_factory=dict, description="env options (KEY=VALUE)")

    @field_validator("variants")
    @classmethod
    def _variants(cls, value: list[str]) -> list[str]:
        from evu_programs.program.variants import get_variant  # DSPy's import: not at CLI start

        if not value:
            raise ValueError("name at least one variant")
        names = [get_variant(v).name for v in value]  # an unknown name lists the valid ones
        if len(set(names)) != len(names):
            raise ValueError("each variant once")
        return names

    @field_validator("decodings")
    @classmethod
    def _decodings(cls, value: list[str]) -> list[str]:
        if not value:
            raise ValueError(f"name at least one decoding: {' and/or '.join(DECODINGS)}")
        for item in value:
            if item not in DECODINGS:  # the unknown item alone, with the valid ones
                raise ValueError(f"unknown decoding {item!r}; decodings are {' and/or '.join(DECODINGS)}")
        return list(dict.fromkeys(value))

    def check(self) -> None:
        """Settings that only make sense together."""
        if self.annotator == "lm" and not self.annotator_model:
            raise EvuError("--annotator lm needs --annotator-model (the LM that writes the fields)")


def _first_error(exc: ValidationError) -> str:
    error = exc.errors()[0]
    where = ".".join(str(p) for p in error["loc"]) or "config"
    return f"{where}: {error['msg']}"


def load_config(path: str | Path | None = None, **given: Any) -> SftCompareConfig:
    """The config from TOML file `path` (if any), then `given` settings on top; one-line errors."""
    values: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise EvuError(f"--config {path}: no such file")
        try:
            values = tomllib.loads(path.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise EvuError(f"--config {path}: not TOML ({exc})") from None
        values = values.get("sft-compare", values)  # a [sft-compare] table or top-level keys
    values.update(given)
    try:
        config = SftCompareConfig(**values)
    except ValidationError as exc:
        raise EvuError(f"sft-compare settings: {_first_error(exc)}") from None
    config.check()
    return config
