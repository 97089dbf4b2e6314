"""Where `--model hf:DIR` generates (`EVU_HF_DEVICE`), and that each placement gets its own
model string, so the CPU's fp32 and a GPU's bf16 never share a cache entry or a stage."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch", reason="the train extra is not installed")  # CI installs it (.[all])


@pytest.fixture
def gpu(monkeypatch):
    """Make torch report a GPU (bf16 unless the test says otherwise); nothing is loaded on it."""

    def set_gpu(visible: bool = True, bf16: bool = True) -> None:
        monkeypatch.setattr(torch.cuda, "is_available", lambda: visible)
        monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda: bf16)

    return set_gpu


@pytest.fixture
def checkpoint(tmp_path):
    """A folder `hf_lm` accepts: a config and a weight file (hashed, never loaded here)."""
    root = tmp_path / "ckpt"
    root.mkdir()
    (root / "config.json").write_text("{}")
    (root / "model.safetensors").write_bytes(b"weights")
    return root


def test_the_cpu_is_fp32_and_auto_takes_a_visible_gpu(gpu, monkeypatch):
    from evu_programs.lm.hf import hf_placement

    gpu(visible=False)
    assert hf_placement("cpu") == hf_placement("auto") == "cpu-fp32"
    gpu(visible=True, bf16=True)
    assert hf_placement("auto") == hf_placement("cuda") == "cuda-bf16"
    assert hf_placement("cpu") == "cpu-fp32"  # asked for, whatever is visible
    gpu(visible=True, bf16=False)
    assert hf_placement("auto") == "cuda-fp16"
    monkeypatch.setenv("EVU_HF_DEVICE", "cpu")
    assert hf_placement() == "cpu-fp32"
    monkeypatch.setenv("EVU_HF_DEVICE", " CUDA ")
    assert hf_placement() == "cuda-fp16"


def test_a_device_it_cannot_use_is_one_line(gpu, monkeypatch):
    from evu_programs.errors import EvuError
    from evu_programs.lm.hf import hf_placement

    with pytest.raises(EvuError, match="unknown device 'tpu'.*valid: auto, cpu, cuda") as bad:
        hf_placement("tpu")
    assert "\n" not in str(bad.value)
    gpu(visible=False)
    monkeypatch.setenv("EVU_HF_DEVICE", "cuda")
    with pytest.raises(EvuError, match="torch sees no GPU"):
        hf_placement()


def test_each_placement_has_its_own_model_string(gpu, checkpoint, monkeypatch):
    from evu_programs.lm.configure import make_lm
    from evu_programs.lm.hf import checkpoint_fingerprint

    stem = f"hf/ckpt@{checkpoint_fingerprint(checkpoint)}"
    gpu(visible=False)
    assert make_lm(f"hf:{checkpoint}").model == stem  # unchanged: the CPU's caches stay valid
    gpu(visible=True)
    on_gpu = make_lm(f"hf:{checkpoint}")
    assert on_gpu.model == f"{stem}~cuda-bf16" and on_gpu.engine.placement == "cuda-bf16"
    monkeypatch.setenv("EVU_HF_DEVICE", "cpu")
    assert make_lm(f"hf:{checkpoint}").model == stem


def test_the_comparison_keeps_cpu_identities_and_separates_a_gpus(gpu):
    from pydantic import ValidationError

    from evu_programs.experiment.config import SharedProbeSettings
    from evu_programs.experiment.sft_compare import _hf_engine, _hf_suffix

    gpu(visible=False)
    assert _hf_engine() == "hf" and _hf_suffix() == ""  # the eval and probe stages of before
    gpu(visible=True)
    assert _hf_engine() == "hf~cuda-bf16"
    assert SharedProbeSettings(weights=f"checkpoint{_hf_suffix()}").weights == "checkpoint~cuda-bf16"
    with pytest.raises(ValidationError):
        SharedProbeSettings(weights="gguf")


def test_generation_and_training_read_one_dtype_table(gpu, monkeypatch):
    """`lm.hf` and `train.precision` name dtypes the same way (`util.dtypes`), and both see the
    same GPU bf16 answer: a GPU without bf16 generates in fp16 and trains in fp16."""
    from evu_programs.lm.hf import hf_placement
    from evu_programs.train.precision import native_bf16, resolve_precision
    from evu_programs.util.dtypes import DTYPE_NAMES, torch_dtype

    assert [torch_dtype(name) for name in DTYPE_NAMES] == [torch.float32, torch.bfloat16, torch.float16]
    gpu(bf16=False)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda *args: "a test GPU without bf16")
    assert hf_placement("cuda") == "cuda-fp16"
    assert not native_bf16("cuda")
    choice = resolve_precision("auto", "cuda")
    assert choice.dtype == "fp16" and choice.torch_dtype() is torch_dtype("fp16")
    gpu(bf16=True)
    assert hf_placement("cuda") == "cuda-bf16" and resolve_precision("auto", "cuda").dtype == "bf16"
