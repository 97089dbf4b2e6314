"""The policy-gradient loss: TRL's clipped GRPO objective with a k3 KL penalty to the start model.

For a batch of samples (prompt, completion, advantage A), with per-token log-probabilities
`logp` under the policy, `old` under the policy that sampled (detached) and `ref` under the
starting model, all computed from logits divided by the sampling temperature (as TRL does):

    ratio = exp(logp - old)
    pg    = -min(ratio * A, clip(ratio, 1 - eps_low, 1 + eps_high) * A)
    kl    = exp(ref - logp) - (ref - logp) - 1          (the k3 estimator, >= 0)
    loss  = mean over samples of (mean over completion tokens of (pg + beta * kl))

which is `GRPOTrainer._compute_loss` of TRL 1.20 with `loss_type="grpo"` (token-level
importance sampling, two-sided clip, TRL's default eps 0.2) and `use_bias_correction_kl=False`
(the plain k3 estimator, verl's `low_var_kl`). TRL's own defaults differ on both: `dapo`
normalises by the batch's token count, and its KL is weighted by the ratio. The per-token
log-probabilities come from TRL's `selective_log_softmax`, the padding from TRL's `pad`. The
tests check this loss against `GRPOTrainer._compute_loss` on the same inputs.

Rollouts sampled by a server (`--rollout-engine llama.cpp|openai|sglang`) come from another
implementation of the same weights (f16 rounding, other kernels), so the sampled tokens are
slightly off-policy. Where the server reported a token's log-probability `server`, that token's
policy-gradient term is multiplied by the truncated importance weight (TIS)

    w = min(exp(old - server), C)          (detached; C = `rollout_is_cap`, 2 by default)

before the KL term is added, as TRL's `vllm_importance_sampling_correction` does in its
`token_truncate` mode (TRL's own default is `sequence_mask` with C = 3; C = 2 is the TIS
write-up's). Tokens without a reported log-probability keep w = 1, as in TRL. The torch
engine samples the trained weights themselves and is never weighted. The step log gives the mean
|sampling - training| log-probability gap (`logprob_gap`), the mean weight (`is_weight`) and the
share of weighted tokens whose weight was truncated at C (`is_truncated`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from evu_programs.train.grpo_config import GRPOSettings
    from evu_programs.train.grpo_samples import TrainSample

__all__ = ["Batch", "make_batch", "per_token_logps", "grpo_loss", "LossParts", "update_step", "tis_weights"]


@dataclass
class Batch:
    """Left-padded prompts and right-padded completions, as TRL lays them out."""

    prompt_ids: Any
    prompt_mask: Any
    completion_ids: Any
    completion_mask: Any
    advantages: Any  # (B,)


def make_batch(samples: Sequence[TrainSample], pad_id: int) -> Batch:
    """A `Batch` of training samples."""
    import torch
    from trl.trainer.utils import pad

    prompts = [torch.tensor(s.prompt_ids) for s in samples]
    completions = [torch.tensor(s.completion_ids) for s in samples]
    return Batch(
        prompt_ids=pad(prompts, padding_value=pad_id, padding_side="left"),
        prompt_mask=pad([torch.ones_like(p) for p in prompts], padding_value=0, padding_side="left"),
        completion_ids=pad(completions, padding_value=pad_id, padding_side="right"),
        completion_mask=pad([torch.ones_like(c) for c in completions], padding_value=0, padding_side="right"),
        advantages=torch.tensor([s.advantage for s in samples], dtype=torch.float32),
    )


def per_token_logps(model: Any, batch: Batch, temperature: float) -> Any:
    """Log-probabilities of the completion tokens under `model`, logits divided by `temperature`."""
    import torch
    from trl.trainer.utils import selective_log_softmax

    device = getattr(model, "device", "cpu")
    input_ids = torch.cat([batch.prompt_ids, batch.completion_ids], dim=1).to(device)
    mask = torch.cat([batch.prompt_mask, batch.completion_mask], dim=1).to(device)
    keep = batch.completion_ids.size(1)
    logits = model(input_ids=input_ids, attention_mask=mask, logits_to_keep=keep + 1).logits
    logits = logits[:, :-1, :] / temperature  # the logit at i predicts token i + 1
    # back on the CPU beside the batch's masks and advantages (a no-op on a CPU run)
    return selective_log_softmax(logits, batch.completion_ids.to(device)).to("cpu")


@dataclass
class LossParts:
    """The loss to back-propagate and what it is made of (detached, for the log)."""

    loss: Any
    pg_loss: float
    kl: float  # mean k3 KL per completion token
    clip_ratio: float  # share of tokens whose ratio was clipped


def grpo_loss(
    logps: Any,
    old_logps: Any,
    ref_logps: Any | None,
    advantages: Any,
    mask: Any,
    *,
    beta: float = 0.01,
    epsilon_low: float = 0.2,
    epsilon_high: float = 0.2,
    agg: str = "seq-mean",
    is_weights: Any | None = None,
) -> LossParts:
    """The clipped policy-gradient loss plus `beta` times the k3 KL to the reference (see above).
    `agg="token-mean"` averages over every completion token of the batch instead of per sample
    first (verl's `token-mean`, TRL's `bnpo`). `is_weights` (shaped as `logps`, detached): each
    token's importance weight on its policy-gradient term (`tis_weights`); None: all 1."""
    import torch

    mask = mask.to(logps.dtype)
    adv = advantages.unsqueeze(1) if advantages.dim() == 1 else advantages
    ratio = torch.exp(logps - old_logps)
    clipped = torch.clamp(ratio, 1 - epsilon_low, 1 + epsilon_high)
    pg = -torch.min(ratio * adv, clipped * adv)
    if is_weights is not None:
        pg = pg * is_weights
    per_token = pg
    kl = torch.zeros_like(logps)
    if ref_logps is not None and beta != 0.0:
        diff = ref_logps - logps
        kl = torch.exp(diff) - diff - 1
        per_token = pg + beta * kl
    tokens = mask.sum(-1).clamp(min=1.0)
    total = mask.sum().clamp(min=1.0)
    if agg == "token-mean":
        loss = (per_token * mask).sum() / total
    else:
        loss = ((per_token * mask).sum(-1) / tokens).mean()
    was_clipped = ((ratio != clipped).to(logps.dtype) * mask).sum() / total
    return LossParts(
        loss=loss,
        pg_loss=float(((pg * mask).sum(-1) / tokens).mean().detach()),
        kl=float(((kl * mask).sum() / total).detach()),
        clip_ratio=float(was_clipped.detach()),
    )


def tis_weights(old_logps: Any, sampler_logps: Any, known: Any, cap: float) -> tuple[Any, Any]:
    """The truncated importance weights of a batch's tokens, `min(exp(old - sampler), cap)` where
    `known` (a 0/1 mask: the sampler reported that token's log-probability), 1 elsewhere; and the
    0/1 mask of the known tokens whose weight was truncated at `cap`."""
    import torch

    known = known.to(torch.bool)
    raw = torch.exp((old_logps - sampler_logps).masked_fill(~known, 0.0))
    truncated = known & (raw > cap)
    return torch.where(known, raw.clamp(max=cap), torch.ones_like(raw)), truncated.to(old_logps.dtype)


def _sampled(chunk: Sequence[TrainSample], like: Any, mask: Any) -> tuple[Any, Any]:
    """The sampler's log-probabilities of a micro-batch (padded as `like`) and the 0/1 mask of the
    tokens it reported one for (none for a sample without any, NaN entries left out)."""
    import torch

    sampled, known = torch.zeros_like(like, dtype=torch.float32), torch.zeros_like(mask)
    for row, sample in enumerate(chunk):
        if sample.logprobs:
            reported = torch.tensor(sample.logprobs[: len(sample.completion_ids)], dtype=torch.float32)
            finite = torch.isfinite(reported)
            sampled[row, : len(reported)] = torch.where(finite, reported, torch.zeros_like(reported))
            known[row, : len(reported)] = finite.to(mask.dtype) * mask[row, : len(reported)]
    return sampled, known


def _old_logps(model: Any, samples: Sequence[TrainSample], settings: GRPOSettings, pad_id: int,
               autocast: Any) -> list[Any]:  # fmt: skip
    """Each sample's completion log-probabilities under the policy before any update of this
    step: the weights that sampled the rollouts, so the ratio is 1 at the first mini-batch and
    the clip is live after it (verl's `old_log_prob`)."""
    import torch

    found = []
    with torch.no_grad():
        for start in range(0, len(samples), settings.micro_batch):
            chunk = samples[start : start + settings.micro_batch]
            with autocast():
                logps = per_token_logps(model, make_batch(chunk, pad_id), settings.temperature).float()
            found += [logps[row, : len(s.completion_ids)] for row, s in enumerate(chunk)]
    return found


def _padded(rows: Sequence[Any], like: Any) -> Any:
    """`rows` (one 1-D tensor per sample) right-padded into a tensor shaped as `like`."""
    import torch

    out = torch.zeros_like(like, dtype=torch.float32)
    for i, row in enumerate(rows):
        out[i, : len(row)] = row
    return out


def _minibatch(model: Any, ref: Any | None, samples: Sequence[TrainSample], old: Sequence[Any] | None,
               settings: GRPOSettings, pad_id: int, autocast: Any,
               scaler: Any) -> dict[str, float]:  # fmt: skip
    """Gradients of one mini-batch, accumulated over micro-batches of `settings.micro_batch`, and
    its loss figures (the caller steps the optimiser)."""
    import torch

    n = len(samples)
    all_tokens = max(sum(len(s.completion_ids) for s in samples), 1)
    sums = {"loss": 0.0, "pg_loss": 0.0, "kl_tokens": 0.0, "clip_tokens": 0.0, "gap": 0.0,
            "is_weight": 0.0, "is_truncated": 0.0}  # fmt: skip
    tokens = gap_tokens = 0
    correct = settings.rollout_engine != "torch" and settings.rollout_is_cap > 0
    for start in range(0, n, settings.micro_batch):
        chunk = samples[start : start + settings.micro_batch]
        batch = make_batch(chunk, pad_id)
        mask = batch.completion_mask
        with autocast():
            ref_logps = None
            if ref is not None:
                with torch.no_grad():
                    ref_logps = per_token_logps(ref, batch, settings.temperature)
            logps = per_token_logps(model, batch, settings.temperature)
        old_logps = logps.detach().float() if old is None else _padded(old[start : start + len(chunk)], logps)
        # the sampler's own log-probabilities, where it reported them
        sampled, known = _sampled(chunk, logps, mask)
        weights = None
        if correct:
            weights, truncated = tis_weights(old_logps, sampled, known, settings.rollout_is_cap)
            sums["is_weight"] += float((weights * known).sum())
            sums["is_truncated"] += float(truncated.sum())
        parts = grpo_loss(
            logps.float(), old_logps, None if ref_logps is None else ref_logps.float(),
            batch.advantages, mask, beta=settings.kl_coef, epsilon_low=settings.epsilon,
            epsilon_high=settings.epsilon, agg=settings.loss_agg, is_weights=weights,
        )  # fmt: skip
        count = int(mask.sum())
        # each micro-batch's share of the mini-batch: its samples (seq-mean) or its tokens
        share = count / all_tokens if settings.loss_agg == "token-mean" else len(chunk) / n
        scaled = parts.loss * share
        (scaler.scale(scaled) if scaler is not None else scaled).backward()
        tokens += count
        sums["loss"] += float(parts.loss.detach()) * share
        sums["pg_loss"] += parts.pg_loss * len(chunk) / n
        sums["kl_tokens"] += parts.kl * count
        sums["clip_tokens"] += parts.clip_ratio * count
        sums["gap"] += float(((logps.detach().float() - sampled).abs() * known).sum())
        gap_tokens += int(known.sum())
    tokens = max(tokens, 1)
    return {
        "loss": sums["loss"],
        "pg_loss": sums["pg_loss"],
        "kl": sums["kl_tokens"] / tokens,
        "clip_ratio": sums["clip_tokens"] / tokens,
        "gap": sums["gap"],
        "gap_tokens": float(gap_tokens),
        "is_weight": sums["is_weight"] if correct else float("nan"),
        "is_truncated": sums["is_truncated"] if correct else float("nan"),
    }


def update_step(model: Any, ref: Any | None, optimizer: Any, samples: Sequence[TrainSample],
            settings: GRPOSettings, pad_id: int, autocast: Any,
            scaler: Any = None) -> dict[str, Any]:  # fmt: skip
    """The step's update: `settings.update_epochs` passes over `samples` in mini-batches of
    `settings.mini_batch` (default: all of them), one clipped optimiser step per mini-batch; the
    step's loss figures, averaged over its optimiser steps (`grad_norm`: the last one's).
    `scaler`: fp16's loss scaler. With gradient checkpointing the model is in training mode
    while it updates (transformers checkpoints only then; Llama and Qwen have no dropout)."""
    renamed = hasattr(model, "is_activation_checkpointing")  # transformers 5.x's name, else the old one
    checkpointing = bool(
        getattr(model, "is_activation_checkpointing" if renamed else "is_gradient_checkpointing")
    )
    if checkpointing:
        model.train()
    try:
        return _update(model, ref, optimizer, samples, settings, pad_id, autocast, scaler)
    finally:
        model.eval()


def _update(model: Any, ref: Any | None, optimizer: Any, samples: Sequence[TrainSample],
            settings: GRPOSettings, pad_id: int, autocast: Any, scaler: Any) -> dict[str, Any]:  # fmt: skip
    import torch

    size = settings.mini_batch or len(samples)
    several = settings.update_epochs > 1 or size < len(samples)
    old = _old_logps(model, samples, settings, pad_id, autocast) if several else None
    figures, grad_norm = [], 0.0
    for _ in range(settings.update_epochs):
        for start in range(0, len(samples), size):
            optimizer.zero_grad(set_to_none=True)
            chunk_old = None if old is None else old[start : start + size]
            chunk = samples[start : start + size]
            figures.append(_minibatch(model, ref, chunk, chunk_old, settings, pad_id, autocast, scaler))
            if scaler is not None:
                scaler.unscale_(optimizer)
            grad_norm = float(torch.nn.utils.clip_grad_norm_(model.parameters(), settings.max_grad_norm))
            if scaler is not None:
                scaler.step(optimizer)
                scaler.update()
            else:
                optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    mean = {k: sum(f[k] for f in figures) / len(figures) for k in ("loss", "pg_loss", "kl", "clip_ratio")}
    gap_tokens = sum(f["gap_tokens"] for f in figures)
    weighted = gap_tokens and not math.isnan(figures[0]["is_weight"])  # served rollouts with log-probs
    return {
        **mean,
        "grad_norm": grad_norm,
        "logprob_gap": sum(f["gap"] for f in figures) / gap_tokens if gap_tokens else None,
        "is_weight": sum(f["is_weight"] for f in figures) / gap_tokens if weighted else None,
        "is_truncated": sum(f["is_truncated"] for f in figures) / gap_tokens if weighted else None,
        "updates": len(figures),
    }
