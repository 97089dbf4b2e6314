"""The GRPO loop end to end on the light env with a tiny offline model: 2 steps, G=2.

The tiny model is randomly initialised (tiny_lm.py, its tokenizer trained here on the light
env's own prompts), so its episodes are real but poor; the loop's bookkeeping is checked
against what the episodes did, the KL against the starting model, and the checkpoint by
playing a real step under `evu run`."""

from __future__ import annotations

import json
import math

import pytest

pytestmark = pytest.mark.slow

VARIANT = "nothinking+dbi"


@pytest.fixture(scope="module")
def light_tiny(tmp_path_factory):
    """A tiny base model whose tokenizer was trained on a real light-env gold episode's calls."""
    from tiny_lm import build_tiny_base

    import evu_programs as evu
    from evu_programs.testing.lightenv import LIGHT_SPEC, LightEnv
    from evu_programs.testing.scripted import ScriptedLM, gold_responder

    task = LIGHT_SPEC.tasks("seen")[0]
    actions = LightEnv().expert_actions(task)
    root = tmp_path_factory.mktemp("light")
    result = evu.run(VARIANT, env=LIGHT_SPEC, tasks=[task], out=root / "gold",
                     model=ScriptedLM(gold_responder(actions)), cache_dir=root / "cache")  # fmt: skip
    assert result.records[0].success
    calls = [c for s in result.records[0].trajectory for c in s.calls]
    texts = [m["content"] for c in calls for m in c.messages] + [c.completion for c in calls]
    return build_tiny_base(texts, root / "base")


def test_update_moves_the_policy_and_kl_starts_at_zero(light_tiny):
    """On a hand-made batch: KL to the start is exactly 0 before the first update, positive after;
    the loss equals the formula computed here by hand from the same log-probabilities."""
    import copy

    import torch
    from transformers import AutoModelForCausalLM

    from evu_programs.train.grpo_config import GRPOSettings
    from evu_programs.train.grpo_loss import grpo_loss, make_batch, per_token_logps, update_step
    from evu_programs.train.grpo_samples import TrainSample

    model = AutoModelForCausalLM.from_pretrained(light_tiny, dtype=torch.float32).eval()
    ref = copy.deepcopy(model).eval().requires_grad_(False)
    samples = [
        TrainSample([5, 6, 7, 8], [9, 10, 11], 1.0, [0.0] * 3),
        TrainSample([5, 6], [12, 13], -1.0, [0.0] * 2),
    ]
    batch = make_batch(samples, pad_id=0)
    assert batch.prompt_ids.tolist() == [[5, 6, 7, 8], [0, 0, 5, 6]]  # prompts left-padded
    assert batch.completion_mask.tolist() == [[1, 1, 1], [1, 1, 0]]  # completions right-padded

    settings = GRPOSettings(learning_rate=1e-2, kl_coef=0.5, micro_batch=1, keep_zero_advantage=True)
    optimizer = torch.optim.AdamW(model.parameters(), lr=settings.learning_rate, weight_decay=0.0)
    import contextlib

    first = update_step(model, ref, optimizer, samples, settings, 0, contextlib.nullcontext)
    assert first["kl"] == 0.0  # the same weights: the k3 estimator is exactly 0
    assert first["clip_ratio"] == 0.0 and first["grad_norm"] > 0

    with torch.no_grad():
        logps = per_token_logps(model, batch, settings.temperature)
        ref_logps = per_token_logps(ref, batch, settings.temperature)
    parts = grpo_loss(logps, logps, ref_logps, batch.advantages, batch.completion_mask, beta=0.5)
    assert parts.kl > 0  # the update moved the policy away from the start
    mask = batch.completion_mask.float()
    diff = ref_logps - logps
    k3 = torch.exp(diff) - diff - 1
    by_hand = (((-batch.advantages[:, None] + 0.5 * k3) * mask).sum(-1) / mask.sum(-1)).mean()
    assert float(parts.loss) == pytest.approx(float(by_hand), rel=1e-5)
    # the step moved the policy the advantages' way: the advantage-weighted change of each
    # completion's mean log-probability rose (what one clipped step on this loss guarantees; the
    # two completions share weights, so each one alone may move either way)
    moved = ((logps - ref_logps) * mask).sum(-1) / mask.sum(-1)
    assert float((batch.advantages * moved).sum()) > 0


def test_token_mean_loss_and_several_updates_with_a_live_clip(light_tiny):
    """`loss_agg="token-mean"` averages over every completion token (a long completion weighs
    more than under seq-mean); `update_epochs` x mini-batches take that many optimiser steps, the
    old log-probs fixed at the rollout's weights, so the ratio leaves 1 and the clip bites."""
    import contextlib

    import torch
    from transformers import AutoModelForCausalLM

    from evu_programs.train.grpo_config import GRPOSettings
    from evu_programs.train.grpo_loss import grpo_loss, make_batch, per_token_logps, update_step
    from evu_programs.train.grpo_samples import TrainSample

    samples = [TrainSample([5, 6, 7, 8], [9, 10, 11, 14, 15], 1.0), TrainSample([5, 6], [12], -1.0)]
    batch = make_batch(samples, pad_id=0)
    model = AutoModelForCausalLM.from_pretrained(light_tiny, dtype=torch.float32).eval()
    with torch.no_grad():
        logps = per_token_logps(model, batch, 1.0)
    mask = batch.completion_mask.float()
    token = grpo_loss(logps, logps, None, batch.advantages, mask, beta=0.0, agg="token-mean").loss
    seq = grpo_loss(logps, logps, None, batch.advantages, mask, beta=0.0).loss
    assert float(token) == pytest.approx((-1.0 * 5 + 1.0 * 1) / 6)  # ratio 1: -A per token
    assert float(seq) == pytest.approx((-1.0 + 1.0) / 2)

    def run(**settings):
        model = AutoModelForCausalLM.from_pretrained(light_tiny, dtype=torch.float32).eval()
        chosen = GRPOSettings(learning_rate=5e-2, kl_coef=0.0, micro_batch=1, **settings)
        optimizer = torch.optim.AdamW(model.parameters(), lr=chosen.learning_rate)
        return update_step(model, None, optimizer, samples, chosen, 0, contextlib.nullcontext)

    once = run()
    assert once["updates"] == 1 and once["clip_ratio"] == 0.0  # old = current: ratio exactly 1
    several = run(update_epochs=3, mini_batch=1, loss_agg="token-mean")
    assert several["updates"] == 6 and several["clip_ratio"] > 0  # later passes see ratio != 1


def test_two_steps_then_the_checkpoint_plays(light_tiny, tmp_path):
    import evu_programs as evu
    from evu_programs.testing.lightenv import LIGHT_SPEC
    from evu_programs.train.grpo_advantage import RewardSpec, advantages, episode_reward
    from evu_programs.train.rollout import outcome_of

    seen = []
    result = evu.train_grpo(
        LIGHT_SPEC,
        VARIANT,
        out=tmp_path / "rl",
        split="seen",
        limit=2,
        base_model=light_tiny,
        steps=2,
        group=2,
        max_steps=2,
        max_response=12,
        learning_rate=1e-3,
        keep_zero_advantage=True,
        workers=2,
        eval_tasks=LIGHT_SPEC.tasks("unseen")[:1],
        on_step=seen.append,
    )
    out = result.out
    assert [e.step for e in result.evaluations] == [0, 2]  # held-out before and after
    assert all(e.episodes == 1 and e.errors == 0 for e in result.evaluations)
    assert len((out / "eval.jsonl").read_text().splitlines()) == 2
    assert [p.step for p in seen] == [1, 2] and [p.step for p in result.points] == [1, 2]
    first = result.points[0]
    assert first.episodes == 2 and first.unusable == 0
    assert first.kl == 0.0  # step 1 trains from the start weights: no distance yet
    assert all(math.isfinite(p.loss) for p in result.points)
    assert first.rollout_s > 0 and first.update_s > 0

    from evu_programs.records import EpisodeRecord

    lines = [json.loads(line) for line in (out / "rollouts.jsonl").read_text().splitlines()]
    assert [line["step"] for line in lines] == [1, 1, 2, 2]
    spec = RewardSpec(0.1, 0.1)
    for step in (1, 2):
        group = [line for line in lines if line["step"] == step]
        assert len({line["task"] for line in group}) == 1  # a group is one task
        records = [EpisodeRecord.model_validate(line["episode"]) for line in group]
        outcomes = [outcome_of(r) for r in records]
        assert [line["reward"] for line in group] == pytest.approx(
            [episode_reward(o, spec) for o in outcomes]
        )
        expected = advantages(outcomes, spec, "grpo")
        for line, row in zip(group, expected, strict=True):
            assert line["advantages"] == pytest.approx(row)
        calls = sum(len(s.calls) for r in records for s in r.trajectory)
        point = result.points[step - 1]
        assert point.samples == calls > 0  # every call of every step is a sample
        for record in records:  # rollouts sample at the paper's 0.8, uncached
            for call in (c for s in record.trajectory for c in s.calls):
                assert call.lm_kwargs.get("temperature") == 0.8 and not call.cached
        invalid = sum(r.invalid_actions for r in records) / sum(r.steps for r in records)
        assert point.invalid_rate == pytest.approx(invalid)

    logged = [json.loads(line) for line in (out / "grpo_log.jsonl").read_text().splitlines()]
    assert [row["step"] for row in logged] == [1, 2]
    assert {"reward", "success", "invalid_rate", "kl", "loss", "step_s", "rollout_s", "update_s",
            "requests_per_generate"} <= set(logged[0])  # fmt: skip
    # two episodes in flight: each generate call took one request or both (torch rollouts)
    assert all(1.0 <= p.requests_per_generate <= 2.0 for p in result.points)
    config = json.loads((out / "train_config.json").read_text())
    assert config["settings"]["group"] == 2 and config["settings"]["kl_coef"] == 0.01
    assert config["paper_departures"]["steps"] == [250, 2]
    assert len(config["tasks"]) == 2 and config["variant"] == VARIANT

    task = LIGHT_SPEC.tasks("unseen")[0]  # the checkpoint plays a real step under `evu run`
    played = evu.run(VARIANT, env=LIGHT_SPEC, tasks=[task], out=tmp_path / "play", model=result.model,
                     max_steps=1, constrain="none", cache_dir=tmp_path / "cache")  # fmt: skip
    record = played.records[0]
    assert record.error is None and record.steps == 1
    assert record.trajectory[0].calls[0].model.startswith("hf/rl@")


def test_served_snapshots_follow_the_live_weights(light_tiny, tmp_path):
    """`LlamaCppPolicy` samples from llama.cpp serving a GGUF of the live weights: greedily it
    writes what torch's greedy decoding of the same weights writes, before and after an update
    that changes that answer, and `sync()` replaces the last snapshot (its file is gone). A
    sampled completion carries llama.cpp's log-probabilities of the tempered distribution: those
    torch computes for the same tokens at the same temperature."""
    pytest.importorskip("xllamacpp")
    import torch
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from evu_programs.train.rollout_lm import PolicyLM
    from evu_programs.train.rollout_served import LlamaCppPolicy

    model = AutoModelForCausalLM.from_pretrained(light_tiny, dtype=torch.float32).eval()
    tokenizer = AutoTokenizer.from_pretrained(light_tiny)
    messages = [{"role": "system", "content": "You are in a house."}, {"role": "user", "content": "go to"}]
    local = PolicyLM(model, tokenizer, max_tokens=8)
    served = LlamaCppPolicy(model, tokenizer, snapshots=tmp_path / "snap", dtype="f32", max_tokens=8)
    try:
        first = served.generate(messages, 8, 0.0)
        assert first.completion_ids == local.generate(messages, 8, 0.0).completion_ids
        assert first.prompt_ids == local.prompt_ids(messages)
        drawn = served.generate(messages, 8, 0.8)
        with torch.no_grad():
            ids = torch.tensor([drawn.prompt_ids + drawn.completion_ids])
            logits = model(ids).logits[0, len(drawn.prompt_ids) - 1 : -1] / 0.8
        theirs = torch.log_softmax(logits, -1).gather(-1, torch.tensor(drawn.completion_ids)[:, None])[:, 0]
        known = [(a, b) for a, b in zip(drawn.logprobs, theirs.tolist(), strict=True) if not math.isnan(a)]
        assert len(drawn.logprobs) == len(drawn.completion_ids) and known
        assert all(a == pytest.approx(b, abs=1e-3) for a, b in known)
        snapshot = next((tmp_path / "snap").glob("policy-*.gguf"))

        # an update: SGD on the live weights until greedy decoding no longer starts the same way
        optimizer = torch.optim.SGD(model.parameters(), lr=0.5)
        prompt = torch.tensor([first.prompt_ids])
        for _ in range(50):
            logits = model(prompt).logits[0, -1]
            if int(logits.argmax()) != first.completion_ids[0]:
                break
            optimizer.zero_grad()
            logits[first.completion_ids[0]].backward()  # lower that token's logit
            optimizer.step()
        served.sync()
        assert not snapshot.exists() and len(list((tmp_path / "snap").glob("policy-*.gguf"))) == 1
        second = served.generate(messages, 8, 0.0)
        assert second.completion_ids == local.generate(messages, 8, 0.0).completion_ids
        assert second.completion_ids[:1] != first.completion_ids[:1]
        sampled = served.generate(messages, 8, 0.8)  # sampling works and stays in the vocabulary
        assert sampled.completion_ids and max(sampled.completion_ids) < len(tokenizer)
    finally:
        served.close()


def test_two_steps_with_served_rollouts(light_tiny, tmp_path):
    """`rollout_engine="llama.cpp"`: the same loop, rollouts sampled by llama.cpp; the snapshots
    are removed at the end and the checkpoint is the trained torch model."""
    pytest.importorskip("xllamacpp")
    import evu_programs as evu
    from evu_programs.testing.lightenv import LIGHT_SPEC

    result = evu.train_grpo(
        LIGHT_SPEC, VARIANT, out=tmp_path / "rl", split="seen", limit=1, base_model=light_tiny,
        steps=2, group=2, max_steps=2, max_response=12, learning_rate=1e-3, keep_zero_advantage=True,
        rollout_engine="llama.cpp", eval_tasks=LIGHT_SPEC.tasks("unseen")[:1],
    )  # fmt: skip
    assert [p.step for p in result.points] == [1, 2]
    assert all(p.episodes == 2 and p.unusable == 0 and p.samples > 0 for p in result.points)
    assert result.points[0].kl == 0.0
    # llama.cpp's log-probabilities reach the update: an f16 snapshot is close to the trainer's
    assert all(p.logprob_gap is not None and p.logprob_gap < 0.05 for p in result.points)
    assert all(
        p.is_truncated is not None and p.is_weight == pytest.approx(1.0, abs=0.05) for p in result.points
    )
    assert all(p.requests_per_generate is None for p in result.points)  # llama.cpp: no torch calls
    assert [e.step for e in result.evaluations] == [0, 2] and all(e.errors == 0 for e in result.evaluations)
    assert not (result.out / "snapshots").exists()
    config = json.loads((result.out / "train_config.json").read_text())
    assert config["settings"]["rollout_engine"] == "llama.cpp"
    assert (result.out / "config.json").is_file()  # the torch checkpoint, `--model hf:OUT`


def test_the_paper_recipe_trains_end_to_end(light_tiny, tmp_path):
    """verl-agent's reward, step normalisation, observation anchors and token-mean loss, with
    several mini-batch updates a step, on the light env; train_config.json records it all."""
    import evu_programs as evu
    from evu_programs.testing.lightenv import LIGHT_SPEC

    result = evu.train_grpo(
        LIGHT_SPEC, VARIANT, out=tmp_path / "rl", split="seen", limit=1, base_model=light_tiny,
        recipe="paper", tasks_per_step=1, estimator="gigpo", steps=2, group=2, max_steps=2,
        max_response=12, learning_rate=1e-3, keep_zero_advantage=True, mini_batch=2, update_epochs=2,
    )  # fmt: skip
    assert all(p.samples > 0 and p.updates == 2 * -(-p.samples // 2) for p in result.points)
    lines = [json.loads(line) for line in (result.out / "rollouts.jsonl").read_text().splitlines()]
    scored = [line for line in lines if line["reward"] is not None]
    assert scored and all(
        line["reward"] == pytest.approx(10.0 * line["success"] - 0.1 * line["invalid_actions"])
        for line in scored
    )  # verl-agent's episode reward: 10 x won, less 0.1 per invalid action
    config = result.config["config"]
    assert (config["recipe"], config["reward"], config["group_norm"], config["anchor"]) == (
        "paper", "verl-agent", "steps", "observation",
    )  # fmt: skip
    assert config["loss_agg"] == "token-mean" and config["weight_decay"] == 0.01
    assert result.config["anchors"].startswith("observation text")  # the record names the rule used


def test_the_critic_learns_the_returns_and_clips_its_value_loss(light_tiny):
    """The value model reads a prompt's last token; trained on fixed returns its clipped value
    loss falls; the clip follows verl's formula."""
    import torch

    from evu_programs.train.critic import Critic, value_loss
    from evu_programs.train.grpo_config import GRPOSettings
    from evu_programs.train.grpo_samples import TrainSample

    v, old, r = torch.tensor([1.0, 0.0]), torch.tensor([0.0, 0.0]), torch.tensor([2.0, 1.0])
    # first: clipped to 0.5, (0.5 - 2)^2 = 2.25 beats (1 - 2)^2 = 1; second: both (0 - 1)^2 = 1
    assert float(value_loss(v, old, r, 0.5)) == pytest.approx(0.5 * (2.25 + 1.0) / 2)
    settings = GRPOSettings(critic_lr=1e-2, micro_batch=2, value_clip=10.0, update_epochs=1)
    critic = Critic(light_tiny, 0, settings)
    prompts = [[5, 6, 7, 8], [5, 6], [9, 10, 11]]
    targets = [1.0, -1.0, 0.5]
    losses = []
    for _ in range(12):
        before = critic.values(prompts)
        samples = [
            TrainSample(p, [1], 0.0, returns=t, old_value=b)
            for p, t, b in zip(prompts, targets, before, strict=True)
        ]
        losses.append(critic.update(samples))
    assert losses[-1] < losses[0] / 4  # the values moved to the returns
    assert critic.update([TrainSample([5], [1], 0.0)]) is None  # nothing to learn without returns


def test_ppo_trains_end_to_end_on_the_light_env(light_tiny, tmp_path):
    """`estimator="ppo"`: the critic values each step, GAE gives the advantages, both models
    update, and each step logs the value loss."""
    import evu_programs as evu
    from evu_programs.testing.lightenv import LIGHT_SPEC

    result = evu.train_grpo(
        LIGHT_SPEC, VARIANT, out=tmp_path / "rl", split="seen", limit=1, base_model=light_tiny,
        estimator="ppo", steps=2, group=2, max_steps=2, max_response=12, learning_rate=1e-3,
        critic_lr=1e-3, keep_zero_advantage=True,
    )  # fmt: skip
    assert all(p.samples > 0 and p.value_loss is not None and p.value_loss >= 0 for p in result.points)
    lines = [json.loads(line) for line in (result.out / "rollouts.jsonl").read_text().splitlines()]
    advantages = [a for line in lines for a in line["advantages"]]
    assert len(advantages) > 1 and abs(sum(advantages) / len(advantages)) < 1e-6  # whitened per step
    assert result.config["config"]["estimator"] == "ppo"


class _Stop(Exception):
    """Raised by a step callback: the run stops there, as a killed one would."""


def test_a_stopped_run_resumes_with_the_losses_of_an_unbroken_one(light_tiny, tmp_path):
    """Checkpoints every 2 steps; a run stopped after step 2 and resumed gives steps 3-4 the
    losses and rewards of a run that was never stopped, with episodes in 2 threads (each episode
    samples from its own seed, not from the threads' order)."""
    import evu_programs as evu
    from evu_programs.errors import EvuError
    from evu_programs.testing.lightenv import LIGHT_SPEC

    settings = dict(
        split="seen", limit=2, base_model=light_tiny, steps=4, group=2, max_steps=2, max_response=12,
        learning_rate=1e-3, keep_zero_advantage=True, workers=2, checkpoint_every=2,
    )  # fmt: skip
    whole = evu.train_grpo(LIGHT_SPEC, VARIANT, out=tmp_path / "whole", **settings)

    def stop_after_two(point):
        if point.step == 2:
            raise _Stop

    with pytest.raises(_Stop):
        evu.train_grpo(LIGHT_SPEC, VARIANT, out=tmp_path / "broken", on_step=stop_after_two, **settings)
    assert sorted(p.name for p in (tmp_path / "broken" / "checkpoints").iterdir()) == ["step-2"]
    with pytest.raises(EvuError, match="other settings: group"):
        evu.train_grpo(LIGHT_SPEC, VARIANT, out=tmp_path / "broken", resume=True, **{**settings, "group": 3})
    resumed = evu.train_grpo(LIGHT_SPEC, VARIANT, out=tmp_path / "broken", resume=True, **settings)
    assert [p.step for p in resumed.points] == [1, 2, 3, 4]
    for a, b in zip(whole.points, resumed.points, strict=True):
        assert (a.reward, a.samples) == (b.reward, b.samples)
        assert a.loss == pytest.approx(b.loss, rel=1e-5, abs=1e-7)
    logged = (tmp_path / "broken" / "grpo_log.jsonl").read_text().splitlines()
    assert [json.loads(line)["step"] for line in logged] == [1, 2, 3, 4]  # no step twice
    with pytest.raises(EvuError, match="no train-grpo run"):
        evu.train_grpo(LIGHT_SPEC, VARIANT, out=tmp_path / "nothing", resume=True, **settings)


def test_a_run_stopped_before_its_first_step_resumes_without_a_second_evaluation(light_tiny, tmp_path):
    """A checkpointed run saves step 0 after its held-out evaluation: stopped there (the first
    step not finished), it resumes without playing the held-out tasks again, and its steps have
    the losses of a run that was never stopped."""
    import evu_programs as evu
    from evu_programs.testing.lightenv import LIGHT_SPEC

    settings = dict(
        split="seen", limit=2, base_model=light_tiny, steps=2, group=2, max_steps=2, max_response=12,
        learning_rate=1e-3, keep_zero_advantage=True, checkpoint_every=2,
        eval_tasks=LIGHT_SPEC.tasks("unseen")[:1],
    )  # fmt: skip
    whole = evu.train_grpo(LIGHT_SPEC, VARIANT, out=tmp_path / "whole", **settings)
    assert sorted(p.name for p in (tmp_path / "whole" / "checkpoints").iterdir()) == ["step-2"]

    def stop_at_the_first_evaluation(point):
        raise _Stop

    with pytest.raises(_Stop):
        evu.train_grpo(LIGHT_SPEC, VARIANT, out=tmp_path / "broken", on_eval=stop_at_the_first_evaluation,
                       **settings)  # fmt: skip
    assert sorted(p.name for p in (tmp_path / "broken" / "checkpoints").iterdir()) == ["step-0"]
    evaluated: list[int] = []
    resumed = evu.train_grpo(LIGHT_SPEC, VARIANT, out=tmp_path / "broken", resume=True,
                             on_eval=lambda point: evaluated.append(point.step), **settings)  # fmt: skip
    assert evaluated == [2]  # the evaluation before the first step was not played again
    assert [e.step for e in resumed.evaluations] == [0, 2]
    assert resumed.evaluations[0] == whole.evaluations[0].model_copy(
        update={"seconds": resumed.evaluations[0].seconds}
    )
    for a, b in zip(whole.points, resumed.points, strict=True):
        assert (a.step, a.reward, a.samples) == (b.step, b.reward, b.samples)
        assert a.loss == pytest.approx(b.loss, rel=1e-5, abs=1e-7)
    logged = (tmp_path / "broken" / "eval.jsonl").read_text().splitlines()
    assert [json.loads(line)["step"] for line in logged] == [0, 2]


def test_lora_grpo_uses_the_base_as_reference_and_saves_merged(light_tiny, tmp_path):
    """With `lora_r`: one model in memory (the reference is the policy with its adapter off, so the
    KL at step 1 is exactly 0), gradient checkpointing on, and the checkpoint is the merged model
    (the adapter kept alone too), with adapter checkpoints to resume from."""
    pytest.importorskip("peft")
    from transformers import AutoModelForCausalLM

    import evu_programs as evu
    from evu_programs.testing.lightenv import LIGHT_SPEC

    settings = dict(
        split="seen", limit=1, base_model=light_tiny, steps=2, group=2, max_steps=2, max_response=12,
        learning_rate=5e-3, keep_zero_advantage=True, lora_r=4, gradient_checkpointing=True,
        device="cpu", save_adapter=True, checkpoint_every=1,
    )  # fmt: skip
    result = evu.train_grpo(LIGHT_SPEC, VARIANT, out=tmp_path / "rl", **settings)
    assert result.points[0].kl == 0.0 and all(p.samples > 0 for p in result.points)
    base = AutoModelForCausalLM.from_pretrained(light_tiny).state_dict()
    assert set(AutoModelForCausalLM.from_pretrained(result.out).state_dict()) == set(base)  # merged
    assert (result.out / "adapter" / "adapter_config.json").is_file()
    assert (result.out / "checkpoints" / "step-2" / "policy" / "adapter_config.json").is_file()
    assert result.config["config"]["lora_r"] == 4


def test_a_lora_update_moves_only_the_adapter(light_tiny):
    """On a hand-made batch (advantages +1 and -1): the adapter's weights move, the base's do not,
    and the KL to the adapter-off reference is 0 before the step and positive after."""
    pytest.importorskip("peft")
    import contextlib

    import torch
    from peft import get_peft_model
    from transformers import AutoModelForCausalLM

    from evu_programs.train.grpo import AdapterOff
    from evu_programs.train.grpo_config import GrpoConfig
    from evu_programs.train.grpo_loss import update_step
    from evu_programs.train.grpo_samples import TrainSample

    settings = GrpoConfig(
        learning_rate=1e-2, kl_coef=0.5, micro_batch=2, lora_r=4, gradient_checkpointing=True
    )
    model = AutoModelForCausalLM.from_pretrained(light_tiny, dtype=torch.float32).eval()
    model.gradient_checkpointing_enable()
    model = get_peft_model(model, settings.lora_config()).eval()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(trainable, lr=settings.learning_rate)
    samples = [TrainSample([5, 6, 7, 8], [9, 10, 11], 1.0), TrainSample([5, 6], [12, 13], -1.0)]
    first = update_step(model, AdapterOff(model), optimizer, samples, settings, 0, contextlib.nullcontext)
    assert first["kl"] == 0.0 and first["grad_norm"] > 0
    moved = {k for k, v in model.state_dict().items() if not torch.equal(v, before[k])}
    assert moved and all("lora_" in k for k in moved)  # only the adapter trains
    second = update_step(model, AdapterOff(model), optimizer, samples, settings, 0, contextlib.nullcontext)
    assert second["kl"] > 0  # the adapter moved the policy away from the base


def test_mem1_trains_with_grpo(light_tiny, tmp_path):
    """MEM1 trains like every other variant: its rollouts are sampled and its internal state is
    part of the completions the update trains on."""
    import evu_programs as evu
    from evu_programs.testing.lightenv import LIGHT_SPEC

    result = evu.train_grpo(
        LIGHT_SPEC, "mem1", out=tmp_path / "rl", split="seen", limit=1, base_model=light_tiny, steps=1,
        group=2, max_steps=2, max_response=16, learning_rate=1e-3, keep_zero_advantage=True,
    )  # fmt: skip
    assert result.points[0].samples > 0 and result.config["variant"] == "mem1"
    line = json.loads((result.out / "rollouts.jsonl").read_text().splitlines()[0])
    prompt = line["episode"]["trajectory"][0]["calls"][0]["messages"][-1]["content"]
    assert "internal" in prompt.lower()  # the MEM1 prompt asks for the internal state
