"""The training loop on a real export: a tiny random LM trains 3 steps, then plays a real step.

Data: every LM call of a real ScienceWorld gold episode (scripted LM), written as TRL
conversational JSONL, the two formats `evu export` writes. Base model: a tiny randomly
initialised Llama with a tokenizer trained offline (tiny_lm.py)."""

from __future__ import annotations

import json
import math
import warnings

import pytest

from tests.train.sft_rows import calls_of, write_sft

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("fmt", ["messages", "prompt-completion"])
def test_prompt_tokens_are_masked(fmt, gold_run, tiny_base, tmp_path):
    from transformers import AutoTokenizer

    from evu_programs.train import build_trainer, read_sft_data

    data = read_sft_data(write_sft(gold_run, tmp_path / f"{fmt}.jsonl", fmt))
    assert data.format == fmt and len(data.samples) == len(calls_of(gold_run)) > 3
    trainer, dropped = build_trainer(
        data, tiny_base, tmp_path / "w", steps=1, learning_rate=1e-3, batch_size=2, max_length=8192
    )
    assert dropped == 0
    tokenizer = AutoTokenizer.from_pretrained(tiny_base)
    completions = {call.completion for call in calls_of(gold_run)}
    batch = next(iter(trainer.get_train_dataloader()))
    for ids, labels, mask in zip(batch["input_ids"], batch["labels"], batch["attention_mask"], strict=True):
        kept = labels != -100
        assert 0 < int(kept.sum()) < int(mask.sum()) / 4  # the target is a small part of the sample
        assert not bool((kept & (mask == 0)).any())  # padding never counts
        first = int(kept.nonzero()[0])
        assert bool(kept[first:][mask[first:] == 1].all())  # one contiguous span: the completion
        prompt = tokenizer.decode(ids[:first])
        assert prompt.rstrip().endswith("<|im_start|>assistant")  # everything before it is masked
        target = tokenizer.decode(ids[kept])
        assert target.removesuffix("\n").removesuffix("<|im_end|>") in completions


def test_three_steps_then_one_real_step(gold_run, tiny_base, tmp_path, sw_spec, gold_task):
    import evu_programs as evu
    from evu_programs.lm.configure import make_lm
    from evu_programs.train import train_sft

    data = write_sft(gold_run, tmp_path / "sft.jsonl", "messages")
    seen = []
    result = train_sft(
        data,
        out=tmp_path / "ckpt",
        base_model=tiny_base,
        steps=3,
        learning_rate=3e-3,
        batch_size=2,
        max_length=8192,
        on_step=seen.append,
    )
    assert [p.step for p in seen] == [1, 2, 3] and len(result.losses) == 3
    assert all(math.isfinite(x) for x in result.losses)
    assert result.losses[-1] < result.losses[0]
    out = result.out
    logged = [json.loads(line)["loss"] for line in (out / "loss.jsonl").read_text().splitlines()]
    assert logged == result.losses
    config = json.loads((out / "train_config.json").read_text())
    assert (
        config["steps"] == 3
        and config["format"] == "messages"
        and config["samples"] == len(calls_of(gold_run))
    )
    from evu_programs.train import resolve_precision

    auto = resolve_precision("auto")  # the default: bf16 only where this CPU computes it natively
    assert (config["precision"], config["precision_asked"], config["precision_reason"]) == (
        auto.dtype,
        "auto",
        auto.reason,
    )
    assert (out / "loss.png").stat().st_size > 0

    from transformers import AutoModelForCausalLM

    trained = AutoModelForCausalLM.from_pretrained(out)
    assert trained.num_parameters() == AutoModelForCausalLM.from_pretrained(tiny_base).num_parameters()

    task, _ = gold_task
    lm = make_lm(f"hf:{out}")
    assert lm.model.startswith("hf/ckpt@")
    first = evu.run(
        "react+evu",
        env=sw_spec,
        tasks=[task],
        out=tmp_path / "run",
        model=lm,
        max_steps=1,
        cache_dir=tmp_path / "cache",
    ).records[0]
    assert first.error is None and first.steps == 1
    call = first.trajectory[0].calls[0]
    sent = calls_of(gold_run)[0].messages  # the program sends the prompt it was trained on
    assert [m["role"] for m in call.messages] == [m["role"] for m in sent]
    assert call.messages[0] == sent[0]  # the system prompt, byte for byte
    assert call.messages[1]["content"].split("\n")[0] == sent[1]["content"].split("\n")[0]  # the goal
    assert call.completion and call.completion_tokens > 0 and call.prompt_tokens > 0 and not call.cached

    # cached like any LM: a new LM on the same checkpoint replays the call without generating
    from evu_programs.lm.meter import CallMeter

    meter = CallMeter()
    with meter.scope("decide"), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # messages= is how the adapter calls in DSPy 3.4
        again = make_lm(f"hf:{out}")(messages=call.messages)
    assert again == [call.completion] and meter.calls[0].cached


def test_cli_trains_and_prints_the_model_string(gold_run, tiny_base, tmp_path):
    from typer.testing import CliRunner

    from evu_programs.cli.app import app

    data = write_sft(gold_run, tmp_path / "pc.jsonl", "prompt-completion")
    args = ["train-sft", str(data), "--out", str(tmp_path / "c"), "--base-model", str(tiny_base)]
    done = CliRunner().invoke(app, [*args, "--steps", "2", "--lr", "3e-3", "--max-length", "8192"])
    assert done.exit_code == 0, done.output
    assert f"--model hf:{tmp_path / 'c'}" in done.stdout and "2 steps" in done.stdout
    assert json.loads((tmp_path / "c" / "train_config.json").read_text())["format"] == "prompt-completion"
    assert len((tmp_path / "c" / "loss.jsonl").read_text().splitlines()) == 2


def test_fingerprint_follows_the_weights(tiny_base, tmp_path):
    import shutil

    import torch
    from transformers import AutoModelForCausalLM

    from evu_programs.lm.hf import checkpoint_fingerprint, hf_lm

    copy = shutil.copytree(tiny_base, tmp_path / "copy")
    assert checkpoint_fingerprint(copy) == checkpoint_fingerprint(tiny_base)
    model = AutoModelForCausalLM.from_pretrained(copy)
    with torch.no_grad():
        next(model.parameters()).add_(1e-3)
    model.save_pretrained(copy)
    assert checkpoint_fingerprint(copy) != checkpoint_fingerprint(tiny_base)
    assert hf_lm(copy).model == f"hf/copy@{checkpoint_fingerprint(copy)}"  # the cache key changes too


def test_gradient_accumulation_trains_as_the_batch_it_sums(gold_run, tiny_base, tmp_path):
    """Batch 1 with 2 accumulated micro-batches takes the optimiser steps of batch 2: the same
    losses (the token mean over both samples) and the same weights after 2 steps. In fp32: on a
    CPU with bf16 instructions `auto` trains in bf16 autocast, whose rounding (5e-5 relative on
    the second loss, measured) is not what this test is about."""
    from transformers import AutoModelForCausalLM

    from evu_programs.train import train_sft

    data = write_sft(gold_run, tmp_path / "m.jsonl", "messages")
    runs = {}
    for name, batch, accum in (("whole", 2, 1), ("summed", 1, 2)):
        runs[name] = train_sft(data, out=tmp_path / name, base_model=tiny_base, steps=2, learning_rate=1e-2,
                               batch_size=batch, grad_accum=accum, max_length=8192, device="cpu",
                               precision="fp32")  # fmt: skip
    assert len(runs["summed"].losses) == 2 and runs["summed"].config.config["grad_accum"] == 2
    assert runs["summed"].losses == pytest.approx(runs["whole"].losses, rel=1e-5)
    runs["single"] = train_sft(data, out=tmp_path / "single", base_model=tiny_base, steps=2,
                               learning_rate=1e-2, batch_size=1, max_length=8192, device="cpu",
                               precision="fp32")  # fmt: skip
    whole, summed, single = (AutoModelForCausalLM.from_pretrained(runs[n].out).state_dict()
                             for n in ("whole", "summed", "single"))  # fmt: skip

    def gap(a, b):
        return max(float((a[k] - b[k]).abs().max()) for k in a)

    # AdamW's first steps move each weight by about lr (1e-2), so float noise shows at ~1e-5
    assert gap(whole, summed) < 1e-3 < gap(whole, single)  # batch 1 alone moves elsewhere


class _Stop(Exception):
    pass


def test_a_stopped_run_resumes_to_the_same_losses(gold_run, tiny_base, tmp_path):
    """A run killed after its step-2 checkpoint, resumed, takes steps 3-4 as a run never stopped
    (the Trainer restores weights, optimiser, scheduler, RNG and the data position); its loss log
    is cut back to the checkpoint and continued."""
    from evu_programs.errors import EvuError
    from evu_programs.train import train_sft
    from evu_programs.train.losslog import read_loss_log

    data = write_sft(gold_run, tmp_path / "m.jsonl", "messages")
    settings = dict(base_model=tiny_base, steps=4, learning_rate=1e-2, batch_size=1, max_length=8192,
                    device="cpu", checkpoint_every=2)  # fmt: skip
    whole = train_sft(data, out=tmp_path / "whole", **settings)

    def stop_at_3(point):
        if point.step == 3:
            raise _Stop

    with pytest.raises(_Stop):
        train_sft(data, out=tmp_path / "cut", on_step=stop_at_3, **settings)
    assert (tmp_path / "cut" / "trainer" / "checkpoint-2").is_dir()
    with pytest.raises(EvuError, match="started with other settings: learning_rate"):
        train_sft(data, out=tmp_path / "cut", resume=True, **{**settings, "learning_rate": 1e-3})
    resumed = train_sft(data, out=tmp_path / "cut", resume=True, **{**settings, "checkpoint_every": 3})
    assert resumed.losses == pytest.approx(whole.losses, rel=1e-5)  # steps 1-2 kept, 3-4 retaken
    assert [p.step for p in read_loss_log(tmp_path / "cut" / "loss.jsonl")] == [1, 2, 3, 4]
    assert not (tmp_path / "cut" / "trainer").exists()  # the finished run keeps only its checkpoint
    with pytest.raises(EvuError, match="no unfinished train-sft run"):
        train_sft(data, out=tmp_path / "cut", resume=True, **settings)


def test_the_experiments_training_stage_goes_on_from_its_checkpoint(gold_run, tiny_base, tmp_path):
    """A training stage of the SFT comparison killed after its step-2 checkpoint is resumed by
    the next invocation (not started again) and finishes with the losses of an unbroken one."""
    from evu_programs.experiment.config import load_config
    from evu_programs.experiment.sft_compare import _Done, _Experiment

    data = write_sft(gold_run, tmp_path / "m.jsonl", "messages")
    config = load_config(env="alfworld", base_model=str(tiny_base), steps=4, batch_size=1,
                         learning_rate=1e-2, max_length=8192, checkpoint_every=2, device="cpu")  # fmt: skip
    done = _Done({"data": str(data)}, "data-id")
    whole = _Experiment(config, tmp_path / "whole", lambda line: None).train("react", 0, done)
    said: list[str] = []

    def killed_at_3(line: str) -> None:
        said.append(line)
        if ": step 3 loss" in line:
            raise _Stop

    with pytest.raises(_Stop):
        _Experiment(config, tmp_path / "cut", killed_at_3).train("react", 0, done)
    said.clear()
    again = _Experiment(config, tmp_path / "cut", said.append).train("react", 0, done)
    assert "train/react/seed-0: resumed" in said
    assert [line.split(": step ")[1].split()[0] for line in said if ": step " in line] == ["3", "4"]
    assert again.identity == whole.identity
    assert again.summary["losses"] == pytest.approx(whole.summary["losses"], rel=1e-5)


def test_a_save_killed_half_way_is_not_resumed_from(tmp_path):
    """A checkpoint folder without `trainer_state.json` (the Trainer writes it last) is a save
    the run was killed in: the last whole one is taken instead, whatever the numbers say."""
    from evu_programs.train.sft_checkpoint import latest_checkpoint

    trainer = tmp_path / "trainer"
    for step, whole in ((25, True), (50, True), (75, False), (100, False)):
        (trainer / f"checkpoint-{step}").mkdir(parents=True)
        if whole:
            (trainer / f"checkpoint-{step}" / "trainer_state.json").write_text("{}")
    (trainer / "checkpoint-x").mkdir()
    assert latest_checkpoint(tmp_path) == trainer / "checkpoint-50"
    assert latest_checkpoint(tmp_path / "none") is None
