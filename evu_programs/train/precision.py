"""Training precision: fp32, or bf16 autocast only where the hardware computes bf16 natively.

TRL's trainer configs turn bf16 on by default. On a CPU without bf16 instructions (AVX2 only,
e.g. AMD Zen 3) PyTorch then falls back to its reference bf16 matmul (`cpublas`, fp32 arithmetic
per dot product), measured there at 4-8x the time of an fp32 step for the same losses. So a
trainer of ours never takes TRL's default: it asks `resolve_precision` and passes the flags it
returns (`PrecisionChoice.trainer_flags()`) into its TRL config.

    choice = resolve_precision("auto")           # device "cpu": what `evu train-sft` trains on
    config = SFTConfig(..., **choice.trainer_flags())
    record["precision"] = choice.dtype

"Native" means: on CUDA, `torch.cuda.is_bf16_supported()`; on a CPU, bf16 instructions
(AVX512-BF16 or AMX-BF16 on x86, the BF16 extension on ARM) AND oneDNN taking bf16 matmuls
(`torch.ops.mkldnn._is_mkldnn_bf16_supported()`), which is what keeps PyTorch off its slow
reference kernel. Torch is imported only when `auto` is resolved."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict

from evu_programs.errors import EvuError
from evu_programs.util.dtypes import DtypeName, cuda_bf16, torch_dtype

__all__ = [
    "PRECISIONS",
    "Precision",
    "PrecisionChoice",
    "check_precision",
    "native_bf16",
    "resolve_precision",
]

Precision = Literal["auto", "fp32", "bf16", "fp16"]
PRECISIONS: tuple[str, ...] = ("auto", "fp32", "bf16", "fp16")
_CPU_BF16_FLAGS = ("avx512_bf16", "amx_bf16", "bf16", "sve_bf16")  # names in torch.cpu.get_capabilities()


class PrecisionChoice(BaseModel):
    """What `resolve_precision` decided: the dtype trained in, what was asked, on what and why."""

    model_config = ConfigDict(frozen=True)

    asked: str
    dtype: DtypeName
    device: str
    reason: str

    def trainer_flags(self) -> dict[str, Any]:
        """`bf16` and `fp16` for a transformers/TRL `TrainingArguments` (both always explicit)."""
        return {"bf16": self.dtype == "bf16", "fp16": self.dtype == "fp16"}

    @property
    def frozen_dtype(self) -> DtypeName:
        """The dtype of weights that never train (a LoRA run's base, GRPO's reference copy): the
        compute dtype on CUDA, where mixed precision casts to it anyway and the weights then take
        2 bytes a parameter instead of 4; fp32 on other devices (the CPU path keeps its numbers)."""
        return self.dtype if self.device == "cuda" else "fp32"

    def torch_dtype(self, name: str | None = None) -> Any:
        """The torch dtype of `name` (fp32, bf16 or fp16; default: the compute dtype)."""
        return torch_dtype(name or self.dtype)

    @property
    def needs_scaler(self) -> bool:
        """fp16 trains with a loss scaler (its range is too narrow for small gradients)."""
        return self.dtype == "fp16"


def _cpu_bf16() -> tuple[bool, str]:
    import torch

    capability = torch.backends.cpu.get_cpu_capability()
    getter = getattr(torch.cpu, "get_capabilities", None)  # absent from older torch: then fp32
    flags = [f for f in _CPU_BF16_FLAGS if getter is not None and getter().get(f)]
    check = getattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", None)
    onednn = bool(check is not None and torch.backends.mkldnn.is_available() and check())
    if flags and onednn:
        return True, f"cpu {capability} with {'+'.join(flags)}, bf16 matmuls in oneDNN"
    missing = "no bf16 instructions" if not flags else "oneDNN takes no bf16 matmul here"
    return False, f"cpu {capability}: {missing}"


def native_bf16(device: str = "cpu") -> bool:
    """True when `device` ("cpu" or "cuda") computes bf16 matmuls natively (see the module doc)."""
    return _native(device)[0]


def _native(device: str) -> tuple[bool, str]:
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            return False, "cuda: no GPU visible"
        ok = cuda_bf16()
        return ok, f"cuda {torch.cuda.get_device_name()}: bf16 {'supported' if ok else 'not supported'}"
    if device == "cpu":
        return _cpu_bf16()
    if device == "mps":
        return False, "mps: fp32 (bf16 autocast on MPS is not relied on)"
    raise EvuError(f"unknown training device {device!r}; valid: cpu, cuda, mps")


def check_precision(precision: str) -> None:
    """Refuse a name outside `PRECISIONS` with a one-line `EvuError` (no torch import)."""
    if precision not in PRECISIONS:
        raise EvuError(f"unknown precision {precision!r}; valid: {', '.join(PRECISIONS)}")


def resolve_precision(precision: str = "auto", device: str = "cpu") -> PrecisionChoice:
    """The precision to train in on `device`: `fp32`, `bf16` and `fp16` as asked (fp16 on CUDA
    only), `auto` -> bf16 where `native_bf16(device)`, else fp16 on CUDA (with a loss scaler) and
    fp32 elsewhere. An unknown name is a one-line `EvuError`. Public so that every trainer of the
    project (SFT, GRPO, ...) resolves it one way and records the choice."""
    check_precision(precision)
    if precision == "fp16" and device != "cuda":
        raise EvuError(f"--precision fp16 trains on CUDA only (with a loss scaler), not on {device}")
    if precision != "auto":
        return PrecisionChoice(asked=precision, dtype=precision, device=device, reason="asked")  # type: ignore[arg-type]
    native, why = _native(device)
    dtype: DtypeName = "bf16" if native else ("fp16" if device == "cuda" else "fp32")
    return PrecisionChoice(asked="auto", dtype=dtype, device=device, reason=why)
