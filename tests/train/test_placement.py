"""Memory savers on the tiny model: a LoRA adapter saved merged (and alone on request), and
gradient checkpointing that gives the losses of a plain run."""

from __future__ import annotations

import pytest

from tests.train.sft_rows import write_sft

pytestmark = pytest.mark.slow


def _train(gold_run, tiny_base, out, **settings):
    from evu_programs.train import train_sft

    data = write_sft(gold_run, out.with_suffix(".jsonl"), "messages")
    return train_sft(data, out=out, base_model=tiny_base, steps=2, learning_rate=1e-2, batch_size=1,
                     max_length=8192, device="cpu", **settings)  # fmt: skip


def test_lora_trains_an_adapter_and_writes_the_merged_checkpoint(gold_run, tiny_base, tmp_path):
    pytest.importorskip("peft")
    import torch
    from transformers import AutoModelForCausalLM

    from evu_programs.train.placement import LORA_TARGETS

    result = _train(gold_run, tiny_base, tmp_path / "lora", lora_r=4, save_adapter=True)
    base = AutoModelForCausalLM.from_pretrained(tiny_base).state_dict()
    merged = AutoModelForCausalLM.from_pretrained(result.out).state_dict()  # a plain checkpoint
    assert set(merged) == set(base)  # no adapter tensors left in it
    changed = {name for name, value in merged.items() if not torch.equal(value, base[name])}
    assert changed and all(any(t in name for t in LORA_TARGETS) for name in changed)
    assert not any("embed" in name or "norm" in name for name in changed)  # only adapted modules moved
    assert (result.out / "adapter" / "adapter_config.json").is_file()
    assert result.config.config["lora_r"] == 4 and result.losses[-1] < result.losses[0]


def test_gradient_checkpointing_gives_the_same_losses(gold_run, tiny_base, tmp_path):
    plain = _train(gold_run, tiny_base, tmp_path / "plain")
    saved = _train(gold_run, tiny_base, tmp_path / "gc", gradient_checkpointing=True)
    assert saved.config.config["gradient_checkpointing"] is True
    assert saved.losses == pytest.approx(plain.losses, rel=1e-4)


def test_the_flag_turns_checkpointing_on_in_the_model(gold_run, tiny_base, tmp_path):
    """Not only the same losses: the trained model really recomputes its activations."""
    from evu_programs.train import build_trainer, read_sft_data
    from evu_programs.train.placement import Placement

    data = read_sft_data(write_sft(gold_run, tmp_path / "m.jsonl", "messages"))
    for on in (False, True):
        trainer, _ = build_trainer(data, tiny_base, tmp_path / f"w{on}", steps=1, learning_rate=1e-3,
                                   batch_size=1, max_length=8192,
                                   placement=Placement(device="cpu", gradient_checkpointing=on))  # fmt: skip
        trainer.train()
        model = trainer.model
        state = getattr(model, "is_activation_checkpointing", None)
        assert (model.is_gradient_checkpointing if state is None else state) is on


def test_the_paper_recipe_schedules_the_learning_rate_over_epochs(gold_run, tiny_base, tmp_path):
    """`recipe="paper"`: lr 1e-5 on a cosine schedule over 3 passes of the data (a given setting
    wins); TRL receives exactly that."""
    from evu_programs.train import build_trainer, read_sft_data
    from evu_programs.train.sft_config import SftConfig

    paper = SftConfig(data="d.jsonl", recipe="paper")
    assert (paper.learning_rate, paper.lr_schedule, paper.epochs) == (1e-5, "cosine", 3)
    assert SftConfig(data="d.jsonl", recipe="paper", epochs=1).epochs == 1
    data = read_sft_data(write_sft(gold_run, tmp_path / "m.jsonl", "messages"))
    trainer, _ = build_trainer(data, tiny_base, tmp_path / "w", steps=5, learning_rate=1e-5, batch_size=4,
                               max_length=8192, epochs=3, lr_schedule="cosine")  # fmt: skip
    assert trainer.args.lr_scheduler_type == "cosine" and trainer.args.num_train_epochs == 3
    assert trainer.args.max_steps == -1  # the epochs rule, not the step count


def test_frozen_weights_take_the_compute_dtype_on_cuda_only(gold_run, tiny_base, tmp_path):
    """A LoRA base and GRPO's reference copy never train: on CUDA they are held in bf16 (2 bytes a
    parameter, what `benchmarks/train_memory.py` counts), the adapter and a full fine-tune's
    weights stay fp32; on the CPU everything stays fp32. The CUDA choice is given to the loaders
    on the CPU here (no GPU in CI): what is checked is the dtype each piece is loaded in."""
    pytest.importorskip("peft")
    import torch

    from evu_programs.train import build_trainer, read_sft_data
    from evu_programs.train.grpo import _load_model
    from evu_programs.train.grpo_config import GrpoConfig
    from evu_programs.train.placement import Placement
    from evu_programs.train.precision import PrecisionChoice

    cuda = PrecisionChoice(asked="auto", dtype="bf16", device="cuda", reason="test")
    cpu = PrecisionChoice(asked="auto", dtype="fp32", device="cpu", reason="test")
    assert (cuda.frozen_dtype, cpu.frozen_dtype) == ("bf16", "fp32")
    assert PrecisionChoice(asked="bf16", dtype="bf16", device="cpu", reason="t").frozen_dtype == "fp32"

    def dtypes(model, trainable):
        return {p.dtype for p in model.parameters() if p.requires_grad is trainable}

    data = read_sft_data(write_sft(gold_run, tmp_path / "m.jsonl", "messages"))
    lora = Placement(device="cpu", lora_r=4)
    trainer, _ = build_trainer(data, tiny_base, tmp_path / "w", steps=1, learning_rate=1e-3, batch_size=1,
                               max_length=8192, placement=lora, precision=cuda)  # fmt: skip
    assert dtypes(trainer.model, False) == {torch.bfloat16} and dtypes(trainer.model, True) == {torch.float32}

    _, model, ref, _ = _load_model(tiny_base, GrpoConfig(lora_r=4, kl_coef=0.01), "cpu", cuda)
    assert dtypes(model, False) == {torch.bfloat16} and dtypes(model, True) == {torch.float32}
    _, model, ref, _ = _load_model(tiny_base, GrpoConfig(kl_coef=0.01), "cpu", cuda)
    assert dtypes(model, True) == {torch.float32} and {p.dtype for p in ref.parameters()} == {torch.bfloat16}
    _, model, ref, _ = _load_model(tiny_base, GrpoConfig(lora_r=4, kl_coef=0.01), "cpu", cpu)
    assert dtypes(model, False) == {torch.float32}
