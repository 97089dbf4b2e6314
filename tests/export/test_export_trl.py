"""TRL's own dataset preparation for `SFTTrainer` accepts both TRL export formats.

Needs the `train` extra (torch, transformers, trl); CI installs it through `.[all]`. The tokenizer
is built here, offline: a byte-level BPE trained on the export's texts with the special tokens and
chat template of SmolLM2 that TRL ships, and the model is a tiny random Llama."""

from __future__ import annotations

from importlib import resources

import pytest

import evu_programs as evu


@pytest.fixture(autouse=True)
def _offline_hub(monkeypatch: pytest.MonkeyPatch) -> None:
    """Tokenizers load from local folders only, for these tests alone (not the whole run)."""
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


trl = pytest.importorskip("trl", reason="needs the train extra")
datasets = pytest.importorskip("datasets")


def _tiny(texts: list[str]):
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import LlamaConfig, LlamaForCausalLM, PreTrainedTokenizerFast

    specials = ["<|endoftext|>", "<|im_start|>", "<|im_end|>"]
    bpe = Tokenizer(models.BPE(unk_token="<|endoftext|>"))
    bpe.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    bpe.decoder = decoders.ByteLevel()
    alphabet = pre_tokenizers.ByteLevel.alphabet()
    bpe.train_from_iterator(texts, trainers.BpeTrainer(vocab_size=600, special_tokens=specials,
                                                       initial_alphabet=alphabet))  # fmt: skip
    start, end = "<|im_start|>", "<|im_end|>"
    tokens = dict(bos_token=start, eos_token=end, unk_token="<|endoftext|>", pad_token=end)
    tokenizer = PreTrainedTokenizerFast(tokenizer_object=bpe, **tokens)
    tokenizer.chat_template = (resources.files("trl") / "chat_templates" / "smollm2.jinja").read_text()
    config = LlamaConfig(vocab_size=len(tokenizer), hidden_size=32, intermediate_size=64, num_hidden_layers=1,
                         num_attention_heads=2, num_key_value_heads=1, max_position_embeddings=8192,
                         pad_token_id=tokenizer.pad_token_id, eos_token_id=tokenizer.eos_token_id,
                         bos_token_id=tokenizer.bos_token_id)  # fmt: skip
    return tokenizer, LlamaForCausalLM(config)


@pytest.mark.parametrize("fmt", ["messages", "prompt-completion"])
def test_sft_trainer_tokenises_an_export(fmt, sw_run, tmp_path):
    result = evu.export(sw_run, fmt, out=tmp_path / "sft.jsonl")
    dataset = datasets.load_dataset("json", data_files=str(result.path), split="train")
    samples = result.selection.samples
    tokenizer, model = _tiny([m["content"] for s in samples for m in s.messages])
    args = trl.SFTConfig(output_dir=str(tmp_path / "trainer"), max_length=8192, report_to="none",
                         use_cpu=True, bf16=False, assistant_only_loss=fmt == "messages",
                         dataset_num_proc=None, save_strategy="no")  # fmt: skip
    trainer = trl.SFTTrainer(model=model, args=args, train_dataset=dataset, processing_class=tokenizer)
    prepared = trainer.train_dataset
    assert len(prepared) == result.samples  # nothing truncated away or dropped as fully masked
    for row, sample in zip(prepared, samples, strict=True):
        ids = row["input_ids"]
        prompt_text = tokenizer.decode(ids)
        assert sample.prompt[0]["content"] in prompt_text and sample.prompt[-1]["content"] in prompt_text
        masked = "completion_mask" if "completion_mask" in row else "labels"
        keep = row[masked] if masked == "completion_mask" else [label != -100 for label in row["labels"]]
        target = tokenizer.decode([i for i, k in zip(ids, keep, strict=True) if k])
        assert target.startswith(sample.completion)  # only the completion (and its end token) is learned
        assert target[len(sample.completion) :].strip() in ("<|im_end|>", "")
