"""Resumable GRPO/PPO runs: a checkpoint every `checkpoint_every` steps, and `resume=True`.

A checkpoint is `OUT/checkpoints/step-N/`: the policy's weights (`policy/`; its adapter alone
under LoRA), the critic's under
PPO (`critic/`), and `state.pt` with the step, the optimisers' states and torch's RNG state. It
is written beside the last one and renamed into place, then the older one is removed, so a run
killed at any moment leaves one whole checkpoint. The run has no learning-rate schedule, so
there is no scheduler state to keep. Sampling needs no saved state either: every episode draws
its seed from the run's seed, the step and its place in the step (`rollout.play_groups`). A run
with held-out tasks also saves `step-0` right after its first evaluation, so one stopped during
its first step resumes without playing them again.

Resuming reads the latest checkpoint, cuts `grpo_log.jsonl`, `rollouts.jsonl` and `eval.jsonl`
back to its step, and goes on from the next step; the run's config must be the one it started
with (how many steps, how often to checkpoint and the thread count may differ)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from evu_programs.errors import EvuError
from evu_programs.train.grpo_records import EvalPoint, GRPOPoint
from evu_programs.train.resume import refuse_other_settings

__all__ = ["save_checkpoint", "restore", "check_resumable", "RESUME_MAY_CHANGE"]
# `t` below is `grpo._Trainer` (typed `Any` here: grpo imports this module, not the reverse)

#: Settings a resumed run may set differently from the run it continues.
#: (`rollout_url`: the served policy's weights are synced to the server on resume, so the run may
#: continue on another server of the same base.)
RESUME_MAY_CHANGE = frozenset(
    {"steps", "checkpoint_every", "workers", "eval_every", "report_to", "rollout_url"}
)
_LOGS = ("grpo_log.jsonl", "rollouts.jsonl", "eval.jsonl")


def _folder(out: Path) -> Path:
    return out / "checkpoints"


def latest(out: Path) -> Path | None:
    """The newest whole checkpoint of the run in `out`, if any."""
    found = [p for p in _folder(out).glob("step-*") if (p / "state.pt").is_file()]
    return max(found, key=lambda p: int(p.name.removeprefix("step-")), default=None)


def save_checkpoint(t: Any, step: int) -> Path:
    """Write the checkpoint of `step` and remove the one before it."""
    import torch

    final = _folder(t.out) / f"step-{step}"
    staging = final.with_name(f".{final.name}.writing")
    shutil.rmtree(staging, ignore_errors=True)
    t.model.save_pretrained(staging / "policy")
    state: dict[str, Any] = {
        "step": step,
        "optimizer": t.optimizer.state_dict(),
        "rng": torch.get_rng_state(),
    }
    if t.critic is not None:
        t.critic.model.save_pretrained(staging / "critic")
        state["critic_optimizer"] = t.critic.optimizer.state_dict()
    torch.save(state, staging / "state.pt")
    previous = latest(t.out)
    shutil.rmtree(final, ignore_errors=True)
    staging.rename(final)
    if previous is not None and previous != final:
        shutil.rmtree(previous, ignore_errors=True)
    return final


def check_resumable(out: Path, config: dict[str, Any]) -> None:
    """Refuse, in one line, a folder that is no run of ours, a run of other settings, or one
    without a checkpoint."""
    try:
        saved = json.loads((out / "train_config.json").read_text(encoding="utf-8"))["config"]
    except (OSError, ValueError, KeyError, TypeError):
        raise EvuError(
            f"--resume: {out} holds no train-grpo run of this version (no train_config.json config)"
        ) from None
    refuse_other_settings(out, saved, config, RESUME_MAY_CHANGE)
    if latest(out) is None:
        raise EvuError(f"--resume: {out} has no checkpoint yet (set --checkpoint-every): start it again")


def _cut_logs(out: Path, step: int) -> None:
    """Keep the log lines of steps up to `step` (an evaluation at `step` included)."""
    for name in _LOGS:
        path = out / name
        if path.is_file():
            kept = [
                line
                for line in path.read_text(encoding="utf-8").splitlines()
                if json.loads(line)["step"] <= step
            ]
            path.write_text("".join(f"{line}\n" for line in kept), encoding="utf-8")


def restore(t: Any) -> int:
    """Load the latest checkpoint into the trainer's live pieces; the step it finished."""
    import torch
    from transformers import AutoModelForCausalLM, AutoModelForSequenceClassification

    found = latest(t.out)
    assert found is not None  # check_resumable refused a run without one
    state = torch.load(found / "state.pt", weights_only=False)
    if t.cfg.lora:  # a PEFT model saves (and loads back) its adapter alone
        from peft import load_peft_weights, set_peft_model_state_dict

        set_peft_model_state_dict(t.model, load_peft_weights(str(found / "policy"), device="cpu"))
    else:
        saved = AutoModelForCausalLM.from_pretrained(
            found / "policy", local_files_only=True, dtype=torch.float32
        )
        t.model.load_state_dict(saved.state_dict())
    t.optimizer.load_state_dict(state["optimizer"])
    if t.critic is not None:
        critic = AutoModelForSequenceClassification.from_pretrained(found / "critic", local_files_only=True)
        t.critic.model.load_state_dict(critic.state_dict())
        t.critic.optimizer.load_state_dict(state["critic_optimizer"])
    torch.set_rng_state(state["rng"])
    t.policy.sync()
    step = int(state["step"])
    _cut_logs(t.out, step)
    t.points = [GRPOPoint.model_validate_json(line) for line in _lines(t.out / "grpo_log.jsonl")]
    t.evaluations = [EvalPoint.model_validate_json(line) for line in _lines(t.out / "eval.jsonl")]
    return step


def _lines(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8").splitlines() if path.is_file() else []
