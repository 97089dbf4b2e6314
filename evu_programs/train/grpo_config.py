"""`GRPOSettings`: every setting of a GRPO run, with the paper's values as defaults.

The paper's RL table (trained there with verl-agent on GPUs): group size 6, learning rate 1e-6,
250 steps, KL coefficient 0.01, rollout temperature 0.8, validation temperature 0.0,
invalid-action penalty 0.1, at most 5120 prompt and 512 response tokens. Those are the defaults
here. Settings the paper does not give are ours and say so in their description.

`GrpoConfig` is the whole verb: these settings, the program (`ProgramConfig`), the tasks
(`TaskChoice`, the split, the held-out split) and the base model. `train_grpo(config)` reads it,
`evu train-grpo` is generated from it, and `train_config.json` holds its dump under `"config"`
beside what the run resolved (base path, task ids, versions)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from evu_programs.errors import EvuError, UnknownNameError
from evu_programs.program.config import PathText, ProgramConfig, TaskChoice
from evu_programs.train.grpo_advantage import ESTIMATORS
from evu_programs.train.placement import Placement
from evu_programs.train.precision import check_precision
from evu_programs.train.recipes import RECIPES, with_recipe
from evu_programs.train.reporting import ReportTo

__all__ = ["GRPOSettings", "GrpoConfig", "PAPER_SETTINGS", "ADAPTER_ENGINES"]

#: The served engines whose server loads each update as a LoRA adapter (`--rollout-url`).
ADAPTER_ENGINES = ("openai", "sglang")

#: The paper's appendix table, by our field names.
PAPER_SETTINGS = {
    "group": 6,
    "learning_rate": 1e-6,
    "steps": 250,
    "kl_coef": 0.01,
    "temperature": 0.8,
    "eval_temperature": 0.0,
    "invalid_penalty": 0.1,
    "max_prompt": 5120,
    "max_response": 512,
}


class GRPOSettings(BaseModel):
    """How a GRPO run trains (which env, variant and tasks are given beside it)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    recipe: Literal["none", "paper"] = Field(
        default="none",
        description="paper: the paper's table with verl-agent's reward, normalisation and loss "
        "(settings given beside it win); none: each setting's own default",
    )

    steps: int = Field(default=250, ge=1, description="optimisation steps (paper: 250)")
    group: int = Field(default=6, ge=2, description="episodes per task in a group (paper: 6)")
    tasks_per_step: int = Field(default=1, ge=1, description="groups per step (ours)")
    learning_rate: float = Field(default=1e-6, gt=0, description="AdamW learning rate (paper: 1e-6)")
    kl_coef: float = Field(
        default=0.01, ge=0, description="beta of the k3 KL to the start model (paper: 0.01)"
    )
    temperature: float = Field(default=0.8, gt=0, description="rollout sampling temperature (paper: 0.8)")
    eval_temperature: float = Field(
        default=0.0, ge=0, description="held-out evaluation temperature (paper: 0.0, greedy)"
    )
    eval_every: int = Field(
        default=0, ge=0, description="with held-out tasks: evaluate every N steps (0: before and after only)"
    )
    invalid_penalty: float = Field(
        default=0.1, ge=0, description="reward lost per invalid action (paper: 0.1)"
    )
    score_weight: float = Field(
        default=0.1, ge=0, lt=1, description="weight of score/100 in the reward, a tie-breaker (ours)"
    )
    max_prompt: int = Field(
        default=5120, ge=16, description="longer step prompts are not trained on (paper: 5120)"
    )
    max_response: int = Field(default=512, ge=1, description="max new tokens per LM call (paper: 512)")
    estimator: str = Field(
        default="grpo", description="grpo (episode groups), gigpo (+ step groups) or ppo (a critic and GAE)"
    )
    gamma: float = Field(
        default=0.95, gt=0, le=1, description="gigpo: discount of step returns (GiGPO's 0.95)"
    )
    step_weight: float = Field(
        default=1.0, ge=0, description="gigpo: weight of the step advantage (GiGPO's 1)"
    )
    lam: float = Field(default=0.95, ge=0, le=1, description="ppo: GAE lambda at the turn level (ours)")
    critic_lr: float = Field(
        default=1e-5, gt=0, description="ppo: the critic's AdamW learning rate (verl's 1e-5)"
    )
    value_clip: float = Field(default=0.5, gt=0, description="ppo: value clip range (verl's 0.5)")
    epsilon: float = Field(default=0.2, gt=0, description="ratio clip range (TRL's default 0.2)")
    max_grad_norm: float = Field(default=1.0, gt=0, description="gradient clipping (TRL's default 1.0)")
    micro_batch: int = Field(default=2, ge=1, description="samples per forward/backward pass (memory, ours)")
    keep_zero_advantage: bool = Field(
        default=False, description="also train on samples whose advantage is 0 (KL term only; ours)"
    )
    max_steps: int | None = Field(default=None, ge=1, description="cap on each episode's step limit")
    workers: int = Field(default=1, ge=1, description="rollout episodes played in parallel threads")
    rollout_engine: Literal["torch", "llama.cpp", "openai", "sglang"] = Field(
        default="torch",
        description="who samples the rollouts: torch (the live model), llama.cpp (an f16 GGUF "
        "snapshot of it on the embedded server, renewed after every update), openai (the "
        "OpenAI-compatible server at --rollout-url, e.g. vLLM) or sglang (the SGLang server at "
        "--rollout-url, through its native /generate); ours",
    )
    rollout_url: str | None = Field(
        default=None,
        description="the served engine's server: openai, its OpenAI base URL "
        "(http://127.0.0.1:8000/v1); sglang, its root (http://127.0.0.1:30000)",
    )
    rollout_sync: Literal["auto", "snapshot", "lora"] = Field(
        default="auto",
        description="how a served engine gets the new weights: snapshot (a GGUF of the whole model, "
        "llama.cpp's) or lora (the saved adapter loaded by the server, openai's and sglang's); auto: "
        "the engine's own",
    )
    rollout_adapters: PathText | None = Field(
        default=None,
        description="lora sync: where adapters are saved for the server to load, a path the server "
        "sees too (default OUT/adapters)",
    )
    rollout_is_cap: float = Field(
        default=2.0,
        ge=0,
        description="served engines: cap C of the truncated importance weight min(exp(trainer - "
        "server logprob), C) on each token's policy loss; 0: no correction (TIS's C=2)",
    )
    seed: int = Field(default=0, description="task order and sampling seed")
    checkpoint_every: int = Field(
        default=0, ge=0, description="save a resumable checkpoint every N steps (0: none; ours)"
    )
    reward: Literal["ours", "verl-agent"] = Field(
        default="ours",
        description="ours: success + score tie-breaker - penalties, shared by the episode's steps; "
        "verl-agent: success_reward x won on every step's sample, the penalty on the invalid step's own",
    )
    success_reward: float = Field(default=10.0, gt=0, description="verl-agent reward: the coefficient of won")
    group_norm: Literal["episodes", "steps"] = Field(
        default="episodes",
        description="normalise over the group's episode rewards (ours) or over every step sample "
        "of the group (verl-agent)",
    )
    norm_std: bool = Field(
        default=True, description="divide by the group's standard deviation (off: GiGPO's mean_norm)"
    )
    anchor: Literal["actions", "observation"] = Field(
        default="actions",
        description="gigpo step groups: the same actions so far (ours) or the same observation "
        "text, revisits included (verl-agent)",
    )
    loss_agg: Literal["seq-mean", "token-mean"] = Field(
        default="seq-mean",
        description="seq-mean: each sample's mean over its tokens, then over samples (ours); "
        "token-mean: over every token of the mini-batch (verl-agent)",
    )
    mini_batch: int | None = Field(
        default=None, ge=1, description="samples per optimiser step (default: the whole step's samples)"
    )
    update_epochs: int = Field(
        default=1, ge=1, description="passes over the step's samples, with the rollout's log-probs as old"
    )
    weight_decay: float = Field(default=0.0, ge=0, description="AdamW weight decay (verl: 0.01)")

    @model_validator(mode="before")
    @classmethod
    def _recipe(cls, data: Any) -> Any:
        return with_recipe(data, "rl", cls.model_fields)

    @field_validator("estimator")
    @classmethod
    def _estimator(cls, value: str) -> str:
        if value not in ESTIMATORS:
            raise UnknownNameError("estimator", value, ESTIMATORS)
        return value

    def departures(self) -> dict[str, tuple[object, object]]:
        """The paper's settings this run changed: name -> (paper, this run). The paper's are its
        table (`PAPER_SETTINGS`) and what `--recipe paper` adds to it (verl-agent's reward, 16
        tasks per step, gradient checkpointing, ...), so a run that overrides the recipe lists
        those too."""
        recipe = {k: v for k, v in RECIPES["paper"]["rl"].items() if k in type(self).model_fields}
        paper = {**PAPER_SETTINGS, **recipe}
        return {k: (v, getattr(self, k)) for k, v in paper.items() if getattr(self, k) != v}


class GrpoConfig(GRPOSettings, Placement, TaskChoice, ProgramConfig):
    """Everything `train_grpo` needs besides the output folder (and optional task lists and
    callbacks): the program, the tasks, the base model and the `GRPOSettings`."""

    env: str = Field(
        default="scienceworld", description="an env (see `evu envs`) or an EnvSpec's path pkg.mod:NAME"
    )
    split: str = Field(default="train", description="the split whose tasks are trained on")
    base_model: PathText = Field(
        default="smollm2-135m", description="hf:DIR (an SFT checkpoint), a folder, or smollm2-135m"
    )
    precision: str = Field(default="auto", description="auto, fp32, bf16 or fp16 (CUDA, with a loss scaler)")
    eval_split: str | None = Field(default=None, description="held-out split played before and after")
    eval_limit: int | None = Field(default=None, ge=1, description="only its first N tasks")
    report_to: ReportTo = Field(
        default_factory=lambda: ["none"],
        description="where each step's figures also go: none, tensorboard (OUT/logs) or wandb (where "
        "installed; WANDB_MODE and WANDB_PROJECT apply), or several",
    )

    @field_validator("precision")
    @classmethod
    def _precision(cls, value: str) -> str:
        check_precision(value)
        return value

    def settings(self) -> GRPOSettings:
        """The training settings alone (what `train_config.json` lists under `settings`)."""
        return GRPOSettings(**{name: getattr(self, name) for name in GRPOSettings.model_fields})

    def check(self) -> None:
        """Combinations no single field can judge: the policy is a torch model, so its replies
        are not constrained by a grammar."""
        super().check()
        if self.constraint_kind != "none":
            raise EvuError(f"train-grpo samples without a grammar: --constrain {self.constrain} is not used")
        if self.planner != "none":
            raise EvuError(
                f"train-grpo plays the policy itself: --planner {self.planner} is not used in "
                "training rollouts"
            )
        self.served_sync()

    def served_sync(self) -> str | None:
        """How the rollout engine gets each update's weights (`snapshot` or `lora`; None for the
        torch engine, which samples the live model); a one-line `EvuError` for a combination the
        engine cannot serve."""
        engine, sync = self.rollout_engine, self.rollout_sync
        if engine not in ADAPTER_ENGINES and self.rollout_url is not None:
            raise EvuError(
                f"--rollout-url is the served engine's server (openai, sglang), not used by "
                f"--rollout-engine {engine}"
            )
        if engine == "torch":
            if sync != "auto":
                raise EvuError(
                    "--rollout-sync is for a served engine: --rollout-engine torch samples the live model"
                )
            return None
        if engine == "llama.cpp":
            if sync == "lora":
                raise EvuError(
                    "--rollout-sync lora with --rollout-engine llama.cpp: llama.cpp's server cannot load a "
                    "new adapter while it runs (use --rollout-sync snapshot, or --rollout-engine openai)"
                )
            if self.lora:
                raise EvuError(
                    "--lora-r with --rollout-engine llama.cpp: the snapshot route converts a plain "
                    "checkpoint (use --rollout-engine torch, or openai with a server that loads adapters)"
                )
            return "snapshot"
        if sync == "snapshot":
            raise EvuError(
                f"--rollout-sync snapshot with --rollout-engine {engine}: snapshots are served by the "
                "embedded llama.cpp (use --rollout-engine llama.cpp, or --rollout-sync lora)"
            )
        example = "http://HOST:PORT/v1" if engine == "openai" else "http://HOST:PORT, its root"
        if self.rollout_url is None:
            raise EvuError(f"--rollout-engine {engine} needs --rollout-url, the server's address ({example})")
        if engine == "sglang" and self.rollout_url.rstrip("/").endswith("/v1"):
            raise EvuError(
                "--rollout-engine sglang takes the server's root as --rollout-url (http://HOST:PORT, "
                "no /v1): SGLang serves /generate and its adapter routes there"
            )
        if not self.lora:
            raise EvuError(f"--rollout-engine {engine} syncs the policy as a LoRA adapter: give --lora-r")
        return "lora"
