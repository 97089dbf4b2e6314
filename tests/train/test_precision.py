"""Training precision: `auto` takes bf16 only where the CPU computes it natively, the choice
reaches TRL's arguments and the accelerator, and `train_config.json` records it."""

from __future__ import annotations

import json
import platform
from pathlib import Path

import pytest
import torch
from test_train_cli import _one_line, evu

from evu_programs.errors import EvuError
from evu_programs.train.precision import native_bf16, resolve_precision
from tests.train.sft_rows import write_sft

_AVX2_ONLY = {"architecture": "x86_64", "avx": True, "avx2": True, "fma3": True, "avx512_f": False}


def _cpuinfo_flags() -> set[str]:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


@pytest.mark.skipif(
    platform.machine() != "x86_64" or not Path("/proc/cpuinfo").is_file(), reason="reads x86 /proc/cpuinfo"
)
def test_native_bf16_agrees_with_the_cpu_flags():
    flags = _cpuinfo_flags()
    expected = bool({"avx512_bf16", "amx_bf16"} & flags) and torch.ops.mkldnn._is_mkldnn_bf16_supported()
    assert native_bf16() is expected
    choice = resolve_precision("auto")
    assert choice.dtype == ("bf16" if expected else "fp32") and choice.asked == "auto"
    assert torch.backends.cpu.get_cpu_capability() in choice.reason


def test_a_cpu_without_bf16_instructions_trains_in_fp32(monkeypatch):
    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: _AVX2_ONLY)  # e.g. AMD Zen 3
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: "AVX2")
    choice = resolve_precision("auto")
    assert (choice.dtype, choice.trainer_flags()) == ("fp32", {"bf16": False, "fp16": False})
    assert choice.reason == "cpu AVX2: no bf16 instructions"
    assert resolve_precision("bf16").trainer_flags() == {"bf16": True, "fp16": False}  # asked: obeyed


def test_bf16_instructions_without_onednn_bf16_train_in_fp32(monkeypatch):
    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: {**_AVX2_ONLY, "avx512_bf16": True})
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False)
    assert not native_bf16()
    assert "oneDNN takes no bf16 matmul" in resolve_precision("auto").reason


def test_auto_on_cuda_is_bf16_where_supported_else_fp16(monkeypatch):
    """The CUDA rule, with the GPU's answers stood in: bf16 where the card has it, else fp16
    (which the trainers run with a loss scaler)."""
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda *a: "a stand-in card")
    for supported, dtype in ((True, "bf16"), (False, "fp16")):
        monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda s=supported: s)
        choice = resolve_precision("auto", "cuda")
        assert choice.dtype == dtype and choice.trainer_flags() == {
            "bf16": dtype == "bf16",
            "fp16": dtype == "fp16",
        }
        assert choice.needs_scaler == (dtype == "fp16")


def test_devices_resolve_and_refuse_in_one_line(monkeypatch):
    import torch

    from evu_programs.train.device import resolve_device

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") in ("cpu", "mps") and resolve_device("cpu") == "cpu"
    with pytest.raises(EvuError, match="--device cuda: torch sees no CUDA GPU"):
        resolve_device("cuda")
    with pytest.raises(EvuError, match="unknown device 'tpu'"):
        resolve_device("tpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == "cuda" == resolve_device("cuda")


def test_unknown_names_are_one_line_errors(tmp_path):
    with pytest.raises(EvuError, match=r"unknown precision 'fp8'; valid: auto, fp32, bf16, fp16"):
        resolve_precision("fp8")
    with pytest.raises(EvuError, match="fp16 trains on CUDA only"):
        resolve_precision("fp16")  # the CPU has no loss-scaled fp16 path
    with pytest.raises(EvuError, match="unknown training device 'tpu'"):
        native_bf16("tpu")
    data = tmp_path / "d.jsonl"
    data.write_text(
        '{"messages": [{"role": "user", "content": "a"}, {"role": "assistant", "content": "b"}]}\n'
    )
    done = evu("train-sft", str(data), "--out", str(tmp_path / "o"), "--precision", "half")
    _one_line(done, "unknown precision 'half'")
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
@pytest.mark.parametrize("precision", ["fp32", "bf16", "auto"])
def test_the_choice_reaches_trl(precision, gold_run, tiny_base, tmp_path):
    from evu_programs.train import build_trainer, read_sft_data

    data = read_sft_data(write_sft(gold_run, tmp_path / "m.jsonl", "messages"))
    trainer, _ = build_trainer(
        data, tiny_base, tmp_path / "w", steps=1, learning_rate=1e-3, batch_size=1, max_length=8192,
        precision=precision,
    )  # fmt: skip
    bf16 = resolve_precision(precision).dtype == "bf16"
    assert (trainer.args.bf16, trainer.args.fp16) == (bf16, False)
    assert trainer.accelerator.mixed_precision == ("bf16" if bf16 else "no")


@pytest.mark.slow
def test_cli_records_the_precision(gold_run, tiny_base, tmp_path):
    data = write_sft(gold_run, tmp_path / "m.jsonl", "messages")
    out = tmp_path / "c"
    args = ["--base-model", str(tiny_base), "--steps", "1", "--max-length", "8192", "--batch", "1"]
    done = evu("train-sft", str(data), "--out", str(out), *args, "--precision", "fp32")
    assert done.returncode == 0, done.stderr
    assert "1 steps in" in done.stdout and "(fp32)" in done.stdout
    config = json.loads((out / "train_config.json").read_text())
    assert (config["precision"], config["precision_asked"], config["precision_reason"]) == (
        "fp32",
        "fp32",
        "asked",
    )
