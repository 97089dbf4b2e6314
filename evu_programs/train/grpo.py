"""`train_grpo`: reinforcement learning of an agent program's LM on one CPU machine.

    result = train_grpo(LIGHT_SPEC, "nothinking+dbi", split="seen", out="ckpt/rl", steps=10, group=4)
    result = train_grpo(config=GrpoConfig(env="scienceworld", limit=8, steps=2), out="ckpt/rl2")
    evu.run("nothinking+dbi", env=..., model=result.model, constrain="none", out="runs/rl")

The run is a few steps over typed values: the config (`GrpoConfig`) → the trainer's live pieces
(`_Trainer`: program, policy, reference, optimiser) → per step the rollouts (`Rollout`), the
samples (`grpo_samples.StepSamples`), the update and the step's `GRPOPoint`, logged as it ends.

Each step plays `group` real episodes of `tasks_per_step` tasks with the program itself, the
live policy sampling at the rollout temperature (`rollout.py`), scores them (`grpo_advantage.py`:
success, score as a tie-breaker, minus the invalid-action penalty), gives every step's sample
its episode's group-relative advantage (GRPO; GiGPO adds step groups), and takes one AdamW step
on the clipped policy-gradient loss with a k3 KL penalty to the starting model (`grpo_loss.py`).

Why a loop of our own around TRL's pieces rather than `GRPOTrainer(rollout_func=...)`: TRL's
trainer asks a rollout function for exactly one completion per (repeated) prompt of its
dataset, rewards each completion and normalises over consecutive blocks of `num_generations`.
An episode of a belief program is a variable number of self-contained step prompts, each a
sample with its episode's advantage (and, for GiGPO, a step advantage from groups across
episodes); a step prompt is not the previous one plus a reply, so the episode cannot be one
completion with an env mask either. So the loop (rollouts, grouping, micro-batches, the AdamW
step) is ours; the log-probabilities and padding are TRL's functions and the loss is TRL's
`grpo` loss formula, checked against `GRPOTrainer._compute_loss` in the tests.

The output folder: the checkpoint and tokenizer (`--model hf:OUT`), `train_config.json`,
`grpo_log.jsonl` (one line per step), `rollouts.jsonl` (every episode with its reward and
advantage), with matplotlib `grpo.png`, and with `report_to` the same figures in `logs/`
(TensorBoard) or a W&B run (`reporting.Reporter`)."""

from __future__ import annotations

import contextlib
import copy
import datetime
import importlib
import json
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from evu_programs.envs.base import EnvSpec, Task
from evu_programs.envs.registry import get_spec
from evu_programs.envs.registry import tasks as load_tasks
from evu_programs.errors import EvuError
from evu_programs.fileio import claim_output, write_atomic
from evu_programs.lm.ref import ModelRef
from evu_programs.program.agent import EvuProgram
from evu_programs.program.build import build
from evu_programs.program.config import validated
from evu_programs.train.base import prepare_base_model
from evu_programs.train.critic import Critic
from evu_programs.train.deps import require_train_extra, versions
from evu_programs.train.device import resolve_device
from evu_programs.train.grpo_checkpoint import check_resumable, restore, save_checkpoint
from evu_programs.train.grpo_config import GrpoConfig
from evu_programs.train.grpo_loss import update_step
from evu_programs.train.grpo_records import EvalPoint, GRPOPoint, rollout_line, step_point
from evu_programs.train.grpo_samples import StepSamples, step_samples
from evu_programs.train.placement import save_merged
from evu_programs.train.precision import PrecisionChoice, resolve_precision
from evu_programs.train.reporting import Reporter, require_reporting
from evu_programs.train.rollout import play_groups
from evu_programs.train.rollout_lm import PolicyLM
from evu_programs.train.rollout_served import LlamaCppPolicy
from evu_programs.util.threads import compute_threads

__all__ = [
    "EvalPoint",
    "GRPOPoint",
    "GRPOResult",
    "GrpoConfig",
    "train_grpo",
    "grpo_config",
    "resolve_spec",
]


class GRPOResult(BaseModel):
    """What `train_grpo` returns."""

    out: Path
    config: dict[str, Any]
    points: list[GRPOPoint]
    seconds: float
    evaluations: list[EvalPoint] = []

    @property
    def model(self) -> str:
        """The `--model` string that runs this checkpoint under the program."""
        return str(ModelRef.hf(self.out))


def resolve_spec(env: str | EnvSpec) -> EnvSpec:
    """An `EnvSpec`, a registered env name, or the import path `pkg.module:NAME` of a spec (for an
    env that is not registered, such as `evu_programs.testing.lightenv:LIGHT_SPEC`)."""
    if isinstance(env, EnvSpec):
        return env
    if ":" not in env:
        return get_spec(env)
    module, _, attr = env.partition(":")
    try:
        found = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise EvuError(f"--env {env}: cannot import it ({exc})") from None
    if not isinstance(found, EnvSpec):
        raise EvuError(f"--env {env} is a {type(found).__name__}, not an EnvSpec")
    return found


def grpo_config(
    env: str | EnvSpec | None = None,
    variant: str | None = None,
    config: GrpoConfig | None = None,
    **overrides: Any,
) -> tuple[GrpoConfig, EnvSpec]:
    """The run's `GrpoConfig` (from `config`, then `overrides`, then `env` and `variant`) and its
    env's spec; one-line `EvuError`s for bad settings (a `report_to` sink's missing package too)."""
    values = {**(config.model_dump() if config else {}), **overrides}
    spec = resolve_spec(env if env is not None else values.get("env", "scienceworld"))
    if env is not None:
        values["env"] = spec.name if isinstance(env, EnvSpec) else env
    if variant is not None:
        values["variant"] = variant
    cfg: GrpoConfig = validated(GrpoConfig, **values)
    cfg.check()
    require_reporting(cfg.report_to)
    return cfg, spec


def _train_tasks(cfg: GrpoConfig, spec: EnvSpec) -> list[Task]:
    spec.check()
    found = load_tasks(spec, cfg.split, cfg.split_file, cfg.limit)
    if not found:
        raise EvuError(f"no tasks in {spec.name} split {cfg.split!r}")
    return found


@dataclass
class _Trainer:
    """The live pieces of one run, made by `_start` and closed by `close`."""

    cfg: GrpoConfig
    out: Path
    program: EvuProgram
    policy: PolicyLM
    model: Any
    ref: Any | None
    tokenizer: Any
    optimizer: Any
    choice: PrecisionChoice
    key: str  # names the env's transitions for GiGPO's step groups
    order: list[Task]
    held: list[Task]
    critic: Critic | None = None  # ppo only
    scaler: Any | None = None  # fp16 only: the loss scaler
    reporter: Reporter | None = None  # --report-to's sinks, from the first step played
    points: list[GRPOPoint] = field(default_factory=list)
    evaluations: list[EvalPoint] = field(default_factory=list)

    def autocast(self) -> Any:
        """Mixed precision on the run's device (bf16, or fp16 under the loss scaler), else none."""
        import torch

        if self.choice.dtype in ("bf16", "fp16"):
            dtype = torch.bfloat16 if self.choice.dtype == "bf16" else torch.float16
            return torch.autocast(self.choice.device, dtype=dtype)
        return contextlib.nullcontext()

    @property
    def pad_id(self) -> int:
        pad = self.tokenizer.pad_token_id
        return int(pad if pad is not None else self.tokenizer.eos_token_id)

    def close(self) -> None:
        self.program.close()
        self.policy.close()
        if self.reporter is not None:
            self.reporter.close()


def _load_model(
    base_path: Path, cfg: GrpoConfig, device: str, choice: PrecisionChoice
) -> tuple[Any, Any, Any | None, Any]:
    """The tokenizer, the policy model on `device` (with a LoRA adapter when asked), the frozen
    reference (only with a KL term: under LoRA the same model with its adapter off, no second
    copy) and AdamW over what trains. Frozen weights (a LoRA base, the reference copy) are held
    in `choice.frozen_dtype`: the compute dtype on CUDA, fp32 elsewhere."""
    import torch
    from transformers import AutoModelForCausalLM, AutoTokenizer

    torch.set_num_threads(compute_threads())
    tokenizer = AutoTokenizer.from_pretrained(base_path, local_files_only=True)
    if not tokenizer.chat_template:
        raise EvuError(f"the base model at {base_path} has no chat template")
    frozen = choice.torch_dtype(choice.frozen_dtype)
    dtype = frozen if cfg.lora else torch.float32
    model = AutoModelForCausalLM.from_pretrained(base_path, local_files_only=True, dtype=dtype)
    model.to(device).eval()  # no dropout in rollouts or updates: the KL at step 1 is exactly 0
    if cfg.gradient_checkpointing:  # transformers 5.x renamed it; take whichever this version has
        (getattr(model, "activation_checkpointing_enable", None) or model.gradient_checkpointing_enable)()
    lora = cfg.lora_config()
    if lora is not None:
        from peft import get_peft_model

        model = get_peft_model(model, lora).eval()
    ref: Any | None = None
    if cfg.kl_coef > 0:
        ref = AdapterOff(model) if lora is not None else _frozen_copy(model, frozen)
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(trainable, lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
    return tokenizer, model, ref, optimizer


def _frozen_copy(model: Any, dtype: Any) -> Any:
    """The reference model of a full fine-tune: a copy of the policy that never trains, in `dtype`."""
    return copy.deepcopy(model).to(dtype).eval().requires_grad_(False)


class AdapterOff:
    """The reference model of a LoRA run: the policy with its adapter switched off (the base)."""

    def __init__(self, model: Any):
        self.model = model

    @property
    def device(self) -> Any:
        return self.model.device

    def __call__(self, **inputs: Any) -> Any:
        with self.model.disable_adapter():
            return self.model(**inputs)


def _start(cfg: GrpoConfig, spec: EnvSpec, out: Path, chosen: list[Task], held: list[Task],
           write_config: bool = True) -> _Trainer:  # fmt: skip
    base_path = prepare_base_model(cfg.base_model)  # before the program: a bad base leaves no env running
    device = resolve_device(cfg.device)
    choice = resolve_precision(cfg.precision, device)
    knobs = {k: v for k, v in cfg.program_fields().items() if k not in ("variant", "env", "mode")}
    program = build(cfg.variant, spec, cfg.mode, **{**knobs, "constrain": "none"})
    tokenizer, model, ref, optimizer = _load_model(base_path, cfg, device, choice)
    out.mkdir(parents=True, exist_ok=True)
    policy_settings: dict[str, Any] = {"name": f"policy-{out.name}", "temperature": cfg.temperature,
                                       "max_tokens": cfg.max_response, "seed": cfg.seed}  # fmt: skip
    policy = _policy(cfg, model, tokenizer, out, policy_settings)
    order = list(chosen)
    random.Random(cfg.seed).shuffle(order)
    key = spec.transition_key(**cfg.env_options) or spec.name
    trainer = _Trainer(cfg, out, program, policy, model, ref, tokenizer, optimizer, choice, key, order, held)
    if choice.needs_scaler:
        import torch

        trainer.scaler = torch.amp.GradScaler(device)
    if cfg.estimator == "ppo":
        trainer.critic = Critic(base_path, trainer.pad_id, cfg, device)
    if write_config:  # a resumed run keeps the file of the run it continues
        write_atomic(
            out / "train_config.json", json.dumps(_record(trainer, spec, base_path, chosen), indent=2)
        )
    return trainer


def _policy(cfg: GrpoConfig, model: Any, tokenizer: Any, out: Path, settings: dict[str, Any]) -> PolicyLM:
    """The policy that samples the rollouts: the live model (torch), or a served copy of it kept
    in step by the config's sync route (`GrpoConfig.served_sync`: a GGUF snapshot on the embedded
    llama.cpp, or a LoRA adapter loaded by an OpenAI-compatible or SGLang server)."""
    sync = cfg.served_sync()
    if sync == "snapshot":
        return LlamaCppPolicy(model, tokenizer, snapshots=out / "snapshots", **settings)
    if sync == "lora":
        from evu_programs.train.rollout_openai import OpenAIPolicy
        from evu_programs.train.rollout_sglang import SGLangPolicy

        adapters = Path(cfg.rollout_adapters) if cfg.rollout_adapters else out / "adapters"
        served = SGLangPolicy if cfg.rollout_engine == "sglang" else OpenAIPolicy
        return served(model, tokenizer, url=str(cfg.rollout_url), adapters=adapters, **settings)
    return PolicyLM(model, tokenizer, **settings)


def _record(t: _Trainer, spec: EnvSpec, base_path: Path, chosen: list[Task]) -> dict[str, Any]:
    """`train_config.json`: the config's dump, and what the run resolved beside it."""
    cfg, anchored = t.cfg, spec.transition_key(**t.cfg.env_options)
    return {
        "config": cfg.model_dump(mode="json"),
        **cfg.model_dump(mode="json", include={"env", "variant", "mode", "history", "env_options"}),
        "env": spec.name,
        "split": cfg.split,
        "split_file": cfg.split_file,
        "limit": cfg.limit,
        "tasks": [task.id for task in chosen],
        "eval_tasks": [task.id for task in t.held],
        "base_model": cfg.base_model,
        "base_path": str(base_path),
        "precision": t.choice.model_dump(),
        "settings": cfg.settings().model_dump(),
        "paper_departures": {k: list(v) for k, v in cfg.departures().items()},
        "anchors": _anchors(cfg.anchor, bool(anchored)),
        "loop": "evu_programs.train.grpo (TRL selective_log_softmax, pad; TRL grpo loss formula)",
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "versions": versions(),
    }


def _anchors(anchor: str, transition_key: bool) -> str:
    """What GiGPO's step groups are keyed by, in words, for `train_config.json`."""
    if anchor == "observation":
        return "observation text (verl-agent's build_step_group)"
    return "envcache transition key" if transition_key else "task+actions"


def _evaluate(t: _Trainer, step: int) -> EvalPoint:
    """The policy on the held-out tasks, one episode each at the evaluation temperature."""
    started = time.perf_counter()
    lm = t.policy.lm.copy(temperature=t.cfg.eval_temperature)
    played = [r for g in play_groups(t.program, t.held, t.policy, 1, t.cfg.workers, lm=lm) for r in g]
    records = [r.record for r in played if r.record.error is None]
    actions = sum(r.steps for r in records)
    point = EvalPoint(
        step=step,
        success=sum(r.success for r in records) / len(records) if records else 0.0,
        score=sum(r.score for r in records) / len(records) if records else 0.0,
        invalid_rate=sum(r.invalid_actions for r in records) / actions if actions else 0.0,
        episodes=len(played),
        errors=len(played) - len(records),
        seconds=round(time.perf_counter() - started, 3),
    )
    with (t.out / "eval.jsonl").open("a", encoding="utf-8") as handle:
        handle.write(point.model_dump_json() + "\n")
    if t.reporter is not None:
        t.reporter.log(point, step, prefix="eval")
    t.evaluations.append(point)
    return point


def _train_step(t: _Trainer, step: int) -> GRPOPoint:
    """One step: this step's tasks played `group` times, their samples, one update; logged."""
    first = (step - 1) * t.cfg.tasks_per_step
    picked = [t.order[(first + i) % len(t.order)] for i in range(t.cfg.tasks_per_step)]
    t0 = time.perf_counter()
    groups = play_groups(t.program, picked, t.policy, t.cfg.group, t.cfg.workers, seed=f"{t.cfg.seed}/{step}")
    t1 = time.perf_counter()
    trained: StepSamples = step_samples(groups, t.cfg, t.key, t.critic.values if t.critic else None)
    update = None
    if trained.samples:
        with t.policy.lock:
            update = update_step(t.model, t.ref, t.optimizer, trained.samples, t.cfg, t.pad_id, t.autocast,
                                 scaler=t.scaler)  # fmt: skip
        t.policy.sync()  # the next rollouts (and evaluation) sample the updated weights
        if t.critic is not None:
            update["value_loss"] = t.critic.update(trained.samples)
    point = step_point(step, groups, trained, update, (t1 - t0, time.perf_counter() - t1))
    with (t.out / "rollouts.jsonl").open("a", encoding="utf-8") as handle:
        for rollout in (r for g in groups for r in g):
            handle.write(rollout_line(step, rollout, trained.scored(rollout)))
    with (t.out / "grpo_log.jsonl").open("a", encoding="utf-8") as handle:
        handle.write(point.model_dump_json() + "\n")
    if t.reporter is not None:
        t.reporter.log(point, step)
    t.points.append(point)
    return point


def _loop(t: _Trainer, on_step: Callable[[GRPOPoint], None] | None,
          on_eval: Callable[[EvalPoint], None] | None, first: int = 1) -> None:  # fmt: skip
    """Every step from `first` on, with the held-out evaluations before (a fresh run), between
    (`eval_every`) and after, and a checkpoint every `checkpoint_every` steps. A checkpointed run
    also saves step 0 after its first evaluation, so a run stopped before its first step's
    checkpoint resumes without playing the held-out tasks again."""
    cfg = t.cfg
    fresh = first == 1 and not t.evaluations  # a run resumed from step 0 has its evaluation
    if fresh:
        for name in ("grpo_log.jsonl", "rollouts.jsonl"):
            (t.out / name).write_text("")

    def evaluate(step: int) -> None:
        if t.held:
            point = _evaluate(t, step)
            if step == 0 and cfg.checkpoint_every:
                save_checkpoint(t, 0)
            if on_eval:
                on_eval(point)

    if fresh:
        evaluate(0)
    for step in range(first, cfg.steps + 1):
        point = _train_step(t, step)
        if cfg.checkpoint_every and step % cfg.checkpoint_every == 0:
            save_checkpoint(t, step)
        if on_step:
            on_step(point)
        if cfg.eval_every and step % cfg.eval_every == 0 and step < cfg.steps:
            evaluate(step)
    evaluate(cfg.steps)


def train_grpo(
    env: str | EnvSpec | None = None,
    variant: str | None = None,
    *,
    out: str | Path,
    config: GrpoConfig | None = None,
    tasks: Sequence[Task] | None = None,
    eval_tasks: Sequence[Task] | None = None,
    on_step: Callable[[GRPOPoint], None] | None = None,
    on_eval: Callable[[EvalPoint], None] | None = None,
    resume: bool = False,
    **overrides: Any,
) -> GRPOResult:
    """Train a base model with GRPO on the episodes a variant plays on an env, into the new
    folder `out`.

    Settings come from `config` (a `GrpoConfig`), then `overrides` (any of its fields: `split`,
    `limit`, `base_model` (`hf:DIR` of an SFT run, a folder, `smollm2-135m`), `mode`, `history`,
    `steps`, `group`, `learning_rate`, `kl_coef`, `estimator`, `workers`, ...; defaults are the
    paper's), then `env` and `variant`. `env` is a registered name, an `EnvSpec`, or a spec's
    import path (`resolve_spec`); `tasks` replaces the split's tasks. The held-out tasks are
    `eval_tasks`, else `eval_split` (and `eval_limit`): the policy plays them once each at
    `eval_temperature` before the first step, after the last, and every `eval_every` steps
    (`EvalPoint`s, in `eval.jsonl`, passed to `on_eval`). `on_step` receives a `GRPOPoint` after
    every step. `resume` continues the run in `out` from its latest checkpoint (`checkpoint_every`;
    see `grpo_checkpoint`). Raises `EvuError` (one line) for bad settings, a used `out`, a
    missing base model or package."""
    cfg, spec = grpo_config(env, variant, config, **overrides)
    out = Path(out)
    if resume:
        check_resumable(out, cfg.model_dump(mode="json"))
    elif out.exists() and (not out.is_dir() or any(out.iterdir())):
        claim_output(out, hint="choose a new --out, or --resume")  # refuses: never train over another folder
    require_train_extra()
    chosen = list(tasks) if tasks is not None else _train_tasks(cfg, spec)
    if eval_tasks is None and cfg.eval_split:
        eval_tasks = load_tasks(spec, cfg.eval_split, limit=cfg.eval_limit)
    trainer = _start(cfg, spec, out, chosen, list(eval_tasks or []), write_config=not resume)
    started = time.perf_counter()
    try:
        first = restore(trainer) + 1 if resume else 1
        trainer.reporter = Reporter(
            out / "logs", cfg.report_to, first=first, config=cfg.model_dump(mode="json")
        )
        _loop(trainer, on_step, on_eval, first)
    finally:
        trainer.close()
    seconds = time.perf_counter() - started
    if cfg.lora:  # the checkpoint is the base with the adapter merged in
        save_merged(trainer.model, out, cfg.save_adapter)
    else:
        trainer.model.save_pretrained(out)
    trainer.tokenizer.save_pretrained(out)
    _plot(out, trainer.points)
    config_file = json.loads((out / "train_config.json").read_text(encoding="utf-8"))
    return GRPOResult(out=out, config=config_file, points=trainer.points, seconds=seconds,
                      evaluations=trainer.evaluations)  # fmt: skip


def _plot(out: Path, points: list[GRPOPoint]) -> None:
    """`grpo.png` when matplotlib (the `plots` extra) is installed."""
    from evu_programs.errors import MissingDependencyError
    from evu_programs.train.grpo_plot import plot_grpo

    try:
        plot_grpo(points, out / "grpo.png")
    except MissingDependencyError:
        return
