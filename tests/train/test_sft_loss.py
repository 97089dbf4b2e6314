"""SFT's loss on the trained positions only (`train/sft_loss.py`) is TRL's loss: the same value,
the same gradients and the same logged entropy and token accuracy, on a batch of real export
samples (a tiny random LM; the collator's labels, so the prompt mask is TRL's)."""

from __future__ import annotations

import pytest

from tests.train.sft_rows import write_sft

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("fmt", ["messages", "prompt-completion"])
def test_the_trained_positions_loss_is_trls(fmt, gold_run, tiny_base, tmp_path):
    import torch
    from trl import SFTTrainer

    from evu_programs.train import build_trainer, read_sft_data
    from evu_programs.train.sft_loss import label_positions_loss

    data = read_sft_data(write_sft(gold_run, tmp_path / f"{fmt}.jsonl", fmt))
    ours, _ = build_trainer(data, tiny_base, tmp_path / "w", steps=1, learning_rate=1e-3, batch_size=3,
                            max_length=8192)  # fmt: skip
    assert type(ours).__name__ == "PositionsTrainer"  # on the CPU
    batch = next(iter(ours.get_train_dataloader()))
    assert (batch["labels"] != -100).float().mean() < 0.5  # mostly prompt, as real samples are
    model = ours.model
    model.train()

    def loss_and_grads(compute):
        model.zero_grad(set_to_none=True)
        loss = compute()
        loss.backward()
        return loss.detach(), [p.grad.clone() for p in model.parameters() if p.grad is not None]

    count = int((batch["labels"][:, 1:] != -100).sum())
    ours._metrics["train"].clear()
    mine, my_grads = loss_and_grads(lambda: ours.compute_loss(model, dict(batch), num_items_in_batch=count))
    mine_metrics = {k: v[-1] for k, v in ours._metrics["train"].items() if k != "num_tokens"}
    ours._metrics["train"].clear()
    theirs, their_grads = loss_and_grads(
        lambda: SFTTrainer.compute_loss(ours, model, dict(batch), num_items_in_batch=count)
    )
    their_metrics = {k: v[-1] for k, v in ours._metrics["train"].items() if k != "num_tokens"}
    assert torch.allclose(mine, theirs, rtol=1e-5, atol=1e-6), (mine, theirs)
    assert len(my_grads) == len(their_grads) > 0
    for a, b in zip(my_grads, their_grads, strict=True):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-6)
    assert mine_metrics.keys() == their_metrics.keys() == {"entropy", "mean_token_accuracy"}
    for key, value in mine_metrics.items():
        assert value == pytest.approx(their_metrics[key], rel=1e-4, abs=1e-6), key
    # without num_items_in_batch the batch's own trained tokens divide the sum, as in TRL
    alone, stats = label_positions_loss(model, dict(batch))
    assert int(stats["tokens"]) == count
    assert torch.allclose(alone.detach(), theirs, rtol=1e-5, atol=1e-6)
