"""`SftCompareConfig`: every setting of the SFT comparison, declared once.

The CLI's options (`evu experiment sft-compare --steps 2 ...`) and a TOML file
(`--config exp.toml`, the same keys) are both made from this model, and `experiment.json` in
the output folder records it. Each stage is played from a typed config of its verb, made here
from this one (`annotate_config`, `sft_config`, `eval_config`, `probe_set_config`), and the
stage's identity is that config's dump (`stage_identity`): a setting added to a verb's config is
part of the identity without another edit, and changing an evaluation setting still reuses the
finished annotation and training."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from evu_programs.errors import EvuError
from evu_programs.export.annotate_config import AnnotateConfig
from evu_programs.runs.config import OPERATIONAL, RunConfig
from evu_programs.train.sft_config import SftConfig

__all__ = [
    "SftCompareConfig",
    "SharedProbeSettings",
    "stage_identity",
    "load_config",
    "DECODINGS",
    "DEFAULT_VARIANTS",
    "CONTEXT_SETTINGS",
    "EXPERT_OPTIONS",
]

DECODINGS = ("none", "actions")
#: The default arms: ReAct, EVU, belief-only (DBI), the length-matched control (a neutral filler
#: field of EVU's mean length) and EVU seeing ReAct's own interleaved context (so that one pair,
#: `react` and `react+evu@interleaved`, differs only in what EVU writes).
DEFAULT_VARIANTS = ("react", "react+evu", "react+dbi", "react+filler", "react+evu@interleaved")
#: `context`: `own` keeps each variant's own context; the others give every arm that context.
CONTEXT_SETTINGS = ("own", "belief", "interleaved")
#: ALFWorld env options that choose the annotation's expert: settings of their own here.
EXPERT_OPTIONS = ("expert", "expert_failure_rate", "expert_seed")


#: Settings left out of a stage's identity while unset: every stage made before they existed was
#: made so, and stays found.
LEFT_OUT_UNSET = frozenset({"filler_tokenizer"})


def stage_identity(config: BaseModel, **replaced: Any) -> dict[str, Any]:
    """What identifies a stage played from `config`: its JSON dump without the settings that
    only change how fast or where calls are cached (`runs.config.OPERATIONAL`) and those of
    `LEFT_OUT_UNSET` that are unset, with `replaced` on top (a path by the identity of the stage
    that wrote it)."""
    dump = config.model_dump(mode="json", exclude=set(OPERATIONAL))
    kept = {k: v for k, v in dump.items() if not (k in LEFT_OUT_UNSET and v is None)}
    return {**kept, **replaced}


class SharedProbeSettings(BaseModel):
    """How a row is probed on the shared cases (`probing.shared`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    cases: Literal["shared"] = "shared"
    max_cases: int | None = None
    weights: str = Field(
        default="checkpoint",
        pattern=r"^checkpoint(~cuda-(bf16|fp16))?$",
        description="what is probed: the trained checkpoint itself, in transformers, whatever engine "
        "plays the evaluation (a GGUF on llama.cpp reads other log-probabilities: its quantized "
        "weights, and sums that depend on what the server's prompt cache held before); fp32 on the "
        "CPU, and `checkpoint~cuda-bf16` (or fp16) where it is read on a GPU (`EVU_HF_DEVICE`)",
    )


class SftCompareConfig(BaseModel):
    """The SFT comparison: the same expert tasks annotated once per variant, the same base model
    trained on each with the same steps and seed, every model played on the same held-out tasks."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    env: str = Field(default="alfworld", description="the environment")
    train_split: str = Field(default="train", description="split whose expert paths are annotated")
    train_limit: int | None = Field(default=None, ge=1, description="only the first N train tasks")
    variants: list[str] = Field(
        default=list(DEFAULT_VARIANTS),
        description="the variants compared, one trained model each (a name may end with @belief or "
        "@interleaved: that arm sees that context)",
    )
    context: Literal["own", "belief", "interleaved"] = Field(
        default="own",
        description="the context every arm sees: own (each variant's), belief (numbered actions, the "
        "previous belief, the observation) or interleaved (past thought/action/result turns)",
    )
    history: int | None = Field(
        default=None, ge=0, description="past turns every arm's prompt keeps (default: all), e.g. 2"
    )
    mode: Literal["fused", "chained"] = Field(default="fused", description="composition mode")
    adapter: Literal["text", "brief"] = Field(
        default="text",
        description="the prompt form every arm is annotated, trained and played with: text (the env's "
        "rules, the step guide, the field descriptions) or brief (the reply format alone: samples about "
        "a quarter as long)",
    )
    annotator: Literal["env", "lm"] = Field(
        default="env", description="who writes the non-action fields: env (true state) or lm"
    )
    annotator_model: str | None = Field(default=None, description="with --annotator lm: the LM that writes")
    expert: Literal["search", "planner"] = Field(
        default="search",
        description="ALFWorld: the expert annotated: search (acts under partial knowledge, with "
        "seeded refused mistakes) or planner (the omniscient planner's path)",
    )
    expert_failure_rate: float | None = Field(
        default=None,
        ge=0,
        le=0.5,
        description="ALFWorld, ScienceWorld: share of injected mistakes (default: the env annotator's)",
    )
    expert_seed: int | None = Field(
        default=None, description="ALFWorld, ScienceWorld: seeds the mistakes (default: the env's)"
    )
    base_model: str = Field(
        default="smollm2-135m", description="smollm2-135m, a transformers checkpoint folder or a .gguf"
    )
    steps: int = Field(default=30, ge=1, description="optimisation steps per trained model")
    seeds: list[int] = Field(
        default=[0], description="training seeds: every arm is trained (and evaluated) once per seed"
    )
    precision: Literal["auto", "fp32", "bf16", "fp16"] = Field(
        default="auto", description="training precision: auto picks bf16 only where it runs natively"
    )
    device: str = Field(default="auto", description="training device: auto, cpu, cuda or mps")
    learning_rate: float = Field(default=1e-4, gt=0, description="training learning rate")
    lr_schedule: Literal["linear", "constant", "cosine"] = Field(
        default="linear", description="learning-rate schedule (linear: TRL's decay to 0; the paper's: cosine)"
    )
    epochs: int | None = Field(default=None, ge=1, description="passes over the data; replaces --steps")
    batch_size: int = Field(default=2, ge=1, description="training batch size")
    max_length: int = Field(default=2048, ge=16, description="longest training sample in tokens")
    checkpoint_every: int = Field(
        default=25,
        ge=0,
        description="training: a resumable checkpoint every N steps (0: none); a killed experiment's "
        "training stage goes on from it",
    )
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
        "(each checkpoint converted to a GGUF of --gguf-dtype and served by the embedded llama.cpp)",
    )
    gguf_dtype: Literal["q8_0", "f16", "q4_0"] = Field(
        default="q8_0",
        description="the GGUF weights of --eval-engine llama.cpp: q8_0 (8-bit blocks; 1.3x as fast "
        "a step as f16 here, the same actions in benchmarks/gguf_engine.py), f16, or q4_0 (for larger "
        "models: a 135M checkpoint solved 3/20 held-out games as q4_0 against 12/20 as q8_0, docs/models.md)",
    )
    workers: int = Field(default=1, ge=1, description="held-out episodes played in parallel")
    backend: Literal["threads", "ray"] = Field(default="threads", description="threads or ray")
    env_options: dict[str, Any] = Field(default_factory=dict, description="env options (KEY=VALUE)")
    dry_run: bool = Field(
        default=False, description="print the stages the experiment would run, and run nothing"
    )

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

    @field_validator("seeds")
    @classmethod
    def _seeds(cls, value: list[int]) -> list[int]:
        if not value:
            raise ValueError("name at least one seed")
        if len(set(value)) != len(value):
            raise ValueError("each seed once")
        return value

    @property
    def arms(self) -> list[str]:
        """The variants as trained and played: each with the `context` setting applied (a name
        that already ends with `@<context>` keeps its own)."""
        if self.context == "own":
            return list(self.variants)
        return [v if "@" in v else f"{v}@{self.context}" for v in self.variants]

    def annotation_env_options(self) -> dict[str, Any]:
        """The env options the annotate stage plays under: `env_options` plus, on ALFWorld, the
        expert settings, always explicit (so an annotation made with another expert is never
        reused)."""
        options = dict(self.env_options)
        if self.env == "alfworld":
            options["expert"] = self.expert
        if self.env in ("alfworld", "scienceworld"):  # the envs whose expert fails on request
            if self.expert_failure_rate is not None:
                options["expert_failure_rate"] = self.expert_failure_rate
            if self.expert_seed is not None:
                options["expert_seed"] = self.expert_seed
        return options

    # -- each stage's config ---------------------------------------------------------------------
    def filler_tokenizer(self, arm: str, annotator: str) -> str | None:
        """The base model in whose tokens an arm that writes the filler has it matched to EVU's
        fields (the loss counts tokens); None for every other arm, whose annotation does not
        change with it."""
        from evu_programs.export.grounded.filler import FILLER_FIELD
        from evu_programs.program.variants import get_variant

        writes = FILLER_FIELD in get_variant(arm.partition("@")[0]).fields
        return self.base_model if writes and annotator == "env" else None

    def annotate_config(self, arm: str) -> AnnotateConfig:
        """The expert annotation of the train tasks under `arm`."""
        return AnnotateConfig(
            variant=arm, env=self.env, split=self.train_split, annotator=self.annotator,
            model=self.annotator_model if self.annotator == "lm" else None, limit=self.train_limit,
            mode=self.mode, history=self.history, env_options=self.annotation_env_options(),
            adapter=self.adapter, filler_tokenizer=self.filler_tokenizer(arm, self.annotator),
        )  # fmt: skip

    def probe_set_config(self, arm: str) -> AnnotateConfig:
        """The held-out tasks' expert paths under `arm`, from the env's true state: the probe's
        shared states."""
        return AnnotateConfig(
            variant=arm, env=self.env, split=self.eval_split, annotator="env", limit=self.eval_limit,
            mode=self.mode, history=self.history, env_options=self.annotation_env_options(),
            adapter=self.adapter, filler_tokenizer=self.filler_tokenizer(arm, "env"),
        )  # fmt: skip

    def sft_config(self, data: str, seed: int) -> SftConfig:
        """The training of one arm's data file with one seed."""
        return SftConfig(
            data=data, base_model=self.base_model, steps=self.steps, learning_rate=self.learning_rate,
            batch_size=self.batch_size, max_length=self.max_length, seed=seed, precision=self.precision,
            epochs=self.epochs, lr_schedule=self.lr_schedule, device=self.device,
            checkpoint_every=self.checkpoint_every,
        )  # fmt: skip

    def eval_config(self, arm: str, decoding: str, model: str) -> RunConfig:
        """One held-out evaluation: `model` playing `arm` under the decoding constraint."""
        return RunConfig(
            variant=arm, env=self.env, split=self.eval_split, constrain=decoding, limit=self.eval_limit,  # type: ignore[arg-type]
            max_steps=self.max_steps, mode=self.mode, history=self.history, env_options=self.env_options,
            model=model, workers=self.workers, backend=self.backend, adapter=self.adapter,
        )  # fmt: skip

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
        given = sorted(set(self.env_options) & set(EXPERT_OPTIONS))
        if given:
            flags = ", ".join("--" + k.replace("_", "-") for k in given)
            raise EvuError(f"set {flags} as settings of their own, not as env options")
        if len(set(self.arms)) != len(self.arms):
            raise EvuError(f"--context {self.context} makes two arms the same: {', '.join(self.arms)}")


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
